"""The downward camera of a sim vehicle: which tags and targets it sees, and how well.

Mount: droneswarm.perception.camera.BODY_FROM_CAMERA_DOWN (optical axis = body down,
image top = nose). Each frame (at `camera.rate_hz` of sim time) the camera looks at every
tag and target; one whose centre projects inside the image (a margin of half a tag) and
lies within `range_m` is a detection.

Two modes:
- "geometric": the true body-FRD position of the object, plus the camera's bias (the
  "confidently wrong" camera; fixed in the world, or in the body for a miscalibrated
  mount, `bias_frame`), plus Gaussian noise with per-body-axis std
  (std_xy_m, std_xy_m, std_z_m) + std_per_m * range. The std reported is that same std,
  or `reported_std_m` when the scenario makes the camera lie about it. Honest cameras are
  therefore consistent: (measured - truth) / reported std has unit variance per axis.
- "render": draws the real grey image with droneswarm.perception.synth.render_view and
  runs the real detector (cv2.aruco AprilTag 36h11 + solvePnP) on it, reporting the
  detector's own noise model (perception.noise). Targets are not tags, so they stay
  geometric in both modes. Render mode costs milliseconds per frame: use it for small
  fleets and the end-to-end tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from droneswarm.perception.camera import BODY_FROM_CAMERA_DOWN, PinholeCamera
from sitl.geometry import se3
from sitl.scenario import Camera as CameraSpec
from sitl.world import World

CameraMode = Literal["geometric", "render"]
KIND_TAG = "tag"
KIND_TARGET = "target"


@dataclass(frozen=True, slots=True)
class Detection:
    """One detection, as TARGET_RELATIVE will carry it.

    position_body_m: (3,) object relative to the vehicle, body FRD, metres.
    pos_std_m: (3,) reported std per body axis. truth_body_m: (3,) the noiseless,
    unbiased value (ground truth for tests).
    """

    kind: str
    object_id: int
    time_us: int  # sim time of the exposure
    position_body_m: np.ndarray
    pos_std_m: np.ndarray
    truth_body_m: np.ndarray


class DownwardCamera:
    """Produces detections for one vehicle from its true pose and the world."""

    def __init__(
        self,
        spec: CameraSpec,
        world: World,
        tag_size_m: float,
        rng: np.random.Generator,
        mode: CameraMode = "geometric",
    ) -> None:
        if mode not in ("geometric", "render"):
            raise ValueError(f"camera_mode: expected 'geometric' or 'render', got {mode!r}")
        self.spec = spec
        self.mode = mode
        self._world = world
        self._rng = rng
        self._tag_size_m = tag_size_m
        self.model = PinholeCamera.from_hfov(spec.width_px, spec.height_px, spec.hfov_deg)
        self._bias = np.array(spec.bias_m, dtype=float)
        self._reported = None if spec.reported_std_m is None else np.array(spec.reported_std_m)
        self.period_us = int(round(1e6 / spec.rate_hz))
        # row order of the points observe() looks at: tags (sorted ids), then targets
        self._ids: list[tuple[str, int]] = [(KIND_TAG, int(i)) for i in world.tag_ids] + [
            (KIND_TARGET, gid) for gid in world.targets
        ]
        self._placements = None
        if mode == "render":
            from droneswarm.perception.synth import TagPlacement, ground_tag_pose

            self._placements = [
                TagPlacement(int(i), ground_tag_pose(*world.tags[int(i)]), tag_size_m)
                for i in world.tag_ids
            ]

    def _std(self, range_m: np.ndarray) -> np.ndarray:
        s = self.spec
        base = np.array([s.std_xy_m, s.std_xy_m, s.std_z_m])
        return base[None, :] + s.std_per_m * range_m[:, None]  # (N,3)

    def observe(
        self, pos_world_m: np.ndarray, r_world_body: np.ndarray, time_us: int
    ) -> list[Detection]:
        """Detections from a vehicle at (3,) pos_world_m with (3,3) attitude body->world."""
        if not self.spec.enabled:
            return []
        w = self._world
        ids = self._ids
        if w.targets:
            t_s = time_us / 1e6
            moving = [m.position_m(t_s) for m in w.targets.values()]
            world_pts = np.vstack([w.tag_positions_m, *moving])  # (N,3)
        else:
            world_pts = w.tag_positions_m
        if not ids:
            return []
        truth_body = (world_pts - pos_world_m) @ r_world_body  # rows: R^T (p - x)
        seen_body = (world_pts + self._bias_world(r_world_body) - pos_world_m) @ r_world_body
        cam = seen_body @ BODY_FROM_CAMERA_DOWN  # rows: R_bc^T body
        rng_m = np.sqrt(np.einsum("ij,ij->i", seen_body, seen_body))
        # in front of the lens and in range; then the pinhole projection (no distortion:
        # PinholeCamera.from_hfov) with the whole tag inside the image (half a tag margin)
        near = np.flatnonzero((cam[:, 2] > 0.05) & (rng_m <= self.spec.range_m))
        if near.size == 0:
            return []
        c = cam[near]
        mdl = self.model
        u = mdl.fx_px * c[:, 0] / c[:, 2] + mdl.cx_px
        v = mdl.fy_px * c[:, 1] / c[:, 2] + mdl.cy_px
        margin = 0.5 * self._tag_size_m * mdl.fx_px / c[:, 2]
        inside = (
            (u >= margin - 0.5)
            & (u <= self.spec.width_px - 0.5 - margin)
            & (v >= margin - 0.5)
            & (v <= self.spec.height_px - 0.5 - margin)
        )
        visible_rows = near[inside]
        out: list[Detection] = []
        sel = visible_rows
        if self.mode == "render":
            tag_rows = [int(i) for i in sel if ids[i][0] == KIND_TAG]
            out.extend(self._render(pos_world_m, r_world_body, time_us, truth_body, ids, tag_rows))
            sel = np.array([i for i in sel if ids[i][0] != KIND_TAG], dtype=int)
        if sel.size == 0:
            return out
        std = self._std(rng_m[sel])
        noise = self._rng.normal(size=(sel.size, 3)) * std
        if self.spec.detect_prob < 1.0:
            detected = self._rng.random(sel.size) < self.spec.detect_prob
        else:
            detected = np.ones(sel.size, dtype=bool)
        for k, i in enumerate(sel):
            if not detected[k]:
                continue
            kind, oid = ids[i]
            reported = std[k] if self._reported is None else self._reported
            out.append(
                Detection(
                    kind,
                    oid,
                    time_us,
                    seen_body[i] + noise[k],
                    reported.copy(),
                    truth_body[i].copy(),
                )
            )
        return out

    def _bias_world(self, r_world_body: np.ndarray) -> np.ndarray:
        """The camera's bias (3,) in the world frame: fixed ("world") or a miscalibrated
        mount that turns with the vehicle ("body", forward-right-down)."""
        if self.spec.bias_frame == "body":
            return np.asarray(r_world_body @ self._bias)
        return self._bias

    def _render(
        self,
        pos_world_m: np.ndarray,
        r_world_body: np.ndarray,
        time_us: int,
        truth_body: np.ndarray,
        ids: list[tuple[str, int]],
        rows: list[int],
    ) -> list[Detection]:
        if not rows:
            return []
        from droneswarm.perception.pipeline import detect_in_render, detection_in_body

        assert self._placements is not None
        # the biased camera: render the world shifted by -bias (everything appears +bias)
        world_from_body = se3(r_world_body, pos_world_m - self._bias_world(r_world_body))
        world_from_cam = world_from_body @ se3(BODY_FROM_CAMERA_DOWN, np.zeros(3))
        wanted = {ids[i][1] for i in rows}
        tags = [p for p in self._placements if p.tag_id in wanted]
        dets = detect_in_render(self.model, world_from_cam, tags, self._tag_size_m, self._rng)
        row_of = {ids[i][1]: i for i in rows}
        out = []
        for d in dets:
            if d.tag_id not in row_of:
                continue
            b = detection_in_body(d, self.model, self._tag_size_m)
            reported = b.pos_std_body_m if self._reported is None else self._reported
            out.append(
                Detection(
                    KIND_TAG,
                    d.tag_id,
                    time_us,
                    b.position_body_m,
                    reported.copy(),
                    truth_body[row_of[d.tag_id]].copy(),
                )
            )
        return out
