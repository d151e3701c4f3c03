"""The end-of-flight summary: how good the shared world model is, and who lied.

Pure numbers in (world build, per-drone inputs, ground truth when the fleet is
simulated), a FlightSummary out. Without ground truth (real vehicles) the error fields
are None. How it is shown: droneswarm.report.tables (text), droneswarm.report.jsondoc
(summary.json), droneswarm.report.verdict (the fused-vs-solo verdict and its reasons).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from droneswarm.fusion import Contribution, FusionConfig, FusionError, Ledger
from droneswarm.mapping.geometry import umeyama
from droneswarm.mavlink.events import Observation
from droneswarm.world.build import DroneFrame, WorldBuild
from droneswarm.world.records import DroneInputs

FrameKind = Literal["gps", "merged", "unaligned"]


@dataclass(frozen=True)
class LandmarkRow:
    tag_id: int
    error_m: float | None  # fused estimate vs truth
    sigma_m: float  # sqrt(trace(cov) / 3): the 1-sigma RMS over x, y, z
    n_accepted: int
    n_rejected: int  # rejected by the gate or quarantined
    best_single_error_m: float | None  # the best single honest drone's own estimate vs truth
    best_single_drone: int | None
    seen_by: tuple[int, ...] = ()  # honest drones that have an own estimate of it
    rule: str = "information-sum"  # or "covariance-intersection"


@dataclass(frozen=True)
class DroneRow:
    sysid: int
    ate_before_m: float | None  # raw odometry, rigidly best-fit to truth
    ate_after_m: float | None  # merged trajectory in the world frame, no re-fit
    accepted: int
    rejected: int
    faulty: bool
    evidence: str  # the ledger's full quarantine evidence ("" when not faulty)
    frame_known: bool
    frame: FrameKind = "gps"  # how its frame was fixed: GPS, the map merge, or not at all
    link_ok: bool = True

    @property
    def evidence_short(self) -> str:
        """One cell's worth: "YES 126/147 rejected" (the full text goes in the notes)."""
        if not self.faulty:
            return "no"
        return f"YES {self.rejected}/{self.accepted + self.rejected} rejected"


@dataclass(frozen=True)
class SoloTag:
    tag_id: int
    own_error_m: float  # the drone's own estimate vs truth
    fused_error_m: float  # the fused estimate vs truth


@dataclass(frozen=True)
class SoloRow:
    """One honest drone's own map vs the fused one, over the tags that drone saw."""

    sysid: int
    n_tags: int
    solo_rms_m: float  # its own estimates vs truth
    fused_rms_m: float  # the fused estimates of the same tags vs truth
    tags: tuple[SoloTag, ...] = ()


@dataclass(frozen=True)
class FlightSummary:
    landmarks: tuple[LandmarkRow, ...]
    drones: tuple[DroneRow, ...]
    target_errors_m: Mapping[int, float] = field(default_factory=dict)
    bytes_shared: int = 0
    bytes_raw: int = 0
    solo: tuple[SoloRow, ...] = ()
    has_truth: bool = True
    notes: tuple[str, ...] = ()  # the world build's notes (a failed merge, ...)

    @property
    def fused_beats_every_drone(self) -> bool | None:
        """Fused map better (RMS vs truth) than each honest drone's own, on its own tags."""
        if not self.solo:
            return None
        return all(r.fused_rms_m < r.solo_rms_m for r in self.solo)

    @property
    def fused_never_worse(self) -> bool | None:
        """Fused map at most as far off (RMS vs truth) as each honest drone's own, on its own
        tags, to 1 um (issue 13's target: a drone whose tags only it saw ties)."""
        if not self.solo:
            return None
        return all(r.fused_rms_m <= r.solo_rms_m + 1e-6 for r in self.solo)

    @property
    def quarantined(self) -> tuple[int, ...]:
        return tuple(d.sysid for d in self.drones if d.faulty)


class OutcomeLike(Protocol):
    """How one drone's part of a phase ended (droneswarm.swarm's DroneOutcome has it)."""

    @property
    def completed(self) -> bool: ...
    @property
    def finished(self) -> bool: ...
    @property
    def last_item(self) -> int: ...
    @property
    def total(self) -> int: ...
    @property
    def reason(self) -> str: ...


@dataclass(frozen=True)
class OutcomeRow:
    completed: bool  # back on the ground with its link up
    finished: bool  # and it had reached its last mission item
    last_item: int  # furthest mission item it reported, -1 none
    total: int
    reason: str = ""  # why it did not complete


class PhaseLike(Protocol):
    """What the report reads of a flight phase (droneswarm.swarm's PhaseReport has it)."""

    @property
    def name(self) -> str: ...
    @property
    def drones(self) -> tuple[int, ...]: ...
    @property
    def wall_s(self) -> float: ...
    @property
    def uploads(self) -> Mapping[int, object]: ...  # str() of each says how it went
    @property
    def outcomes(self) -> Mapping[int, OutcomeLike]: ...


@dataclass(frozen=True)
class PhaseRow:
    name: str
    drones: tuple[int, ...]  # the drones that completed it
    wall_s: float
    uploads: Mapping[int, str] = field(default_factory=dict)  # "31 items" or "FAILED: ..."
    outcomes: Mapping[int, OutcomeRow] = field(default_factory=dict)


@dataclass(frozen=True)
class RunInfo:
    """How the run went, beside what it mapped: phases, warnings, the interruption."""

    phases: tuple[PhaseRow, ...] = ()
    warnings: tuple[str, ...] = ()
    interrupted: bool = False
    on_exit: Mapping[int, str] = field(default_factory=dict)  # what each vehicle was told

    @classmethod
    def of(cls, phases: Sequence[PhaseLike], warnings: Sequence[str] = (),
           interrupted: bool = False, on_exit: Mapping[int, str] | None = None) -> RunInfo:
        rows = tuple(
            PhaseRow(p.name, tuple(p.drones), float(p.wall_s),
                     {int(k): str(v) for k, v in p.uploads.items()},
                     {int(k): OutcomeRow(o.completed, o.finished, o.last_item, o.total,
                                         o.reason) for k, o in p.outcomes.items()})
            for p in phases)
        return cls(rows, tuple(warnings), interrupted, dict(on_exit or {}))


def frame_kind(sysid: int, build: WorldBuild, gps_drones: frozenset[int] | set[int]) -> FrameKind:
    """GPS when the drone's frame came from its GPS, merged when from the map merge."""
    if sysid not in build.frames:
        return "unaligned"
    return "gps" if sysid in gps_drones else "merged"


def ate_m(est: np.ndarray, truth: np.ndarray, align: bool) -> float:
    """RMSE between (N, 3) estimated and true positions, optionally after a rigid fit."""
    if len(est) == 0:
        return float("nan")
    if align and len(est) >= 3:
        T = umeyama(est, truth)
        est = est @ T[:3, :3].T + T[:3, 3]
    return float(np.sqrt(np.mean(np.sum((est - truth) ** 2, axis=1))))


def detections_world_m(observations: Sequence[Observation], frame: DroneFrame | None,
                       fallback: np.ndarray | None = None) -> np.ndarray:
    """(K, 3) world NED positions of one drone's tag detections, through its frame (or the
    (4, 4) `fallback` when it has none; (0, 3) when neither)."""
    obs = [o for o in observations if o.kind == "tag"]
    if not obs or (frame is None and fallback is None):
        return np.zeros((0, 3))
    out = np.empty((len(obs), 3))
    for i, o in enumerate(obs):
        T = frame.at(o.time_us) if frame is not None else np.asarray(fallback)
        out[i] = T[:3, :3] @ o.position_local_m + T[:3, 3]
    return out


def solo_tag_estimates(
    inputs: DroneInputs, frame: DroneFrame, fusion_config: FusionConfig
) -> dict[int, np.ndarray]:
    """What one drone alone believes of each tag, in the world frame (its merged frame)."""
    ledger = Ledger(fusion_config)
    for obs in inputs.observations:
        if obs.kind == "tag":
            T = frame.at(obs.time_us)
            R = T[:3, :3]
            mean = R @ obs.position_local_m + T[:3, 3]
            cov = R @ obs.cov_m2 @ R.T
            try:
                ledger.add(Contribution.from_mean_cov(
                    inputs.sysid, obs.seq, obs.time_us, ("tag", obs.object_id), mean, cov))
            except FusionError:
                continue
    out: dict[int, np.ndarray] = {}
    for key, b in ledger.beliefs().items():
        if isinstance(key, tuple):
            out[int(key[1])] = np.asarray(b.mean)
    return out


def solo_estimates(
    build: WorldBuild, inputs: Mapping[int, DroneInputs], fusion_config: FusionConfig
) -> dict[int, dict[int, np.ndarray]]:
    """sysid -> tag id -> (3,) what each honest drone alone believes (its merged frame)."""
    return {
        sysid: solo_tag_estimates(inputs[sysid], frame, fusion_config)
        for sysid, frame in sorted(build.frames.items())
        if not build.world.drones[sysid].faulty
    }


def solo_rows(
    build: WorldBuild, solo: Mapping[int, Mapping[int, np.ndarray]],
    truth_tags_m: Mapping[int, np.ndarray],
) -> tuple[SoloRow, ...]:
    rows = []
    for sysid, est in sorted(solo.items()):
        tags = [t for t in sorted(est) if t in truth_tags_m and t in build.world.landmarks]
        if not tags:
            continue
        pairs = tuple(
            SoloTag(t, float(np.linalg.norm(est[t] - truth_tags_m[t])),
                    float(np.linalg.norm(build.world.landmarks[t].position_m - truth_tags_m[t])))
            for t in tags)
        own = np.array([p.own_error_m for p in pairs])
        fused = np.array([p.fused_error_m for p in pairs])
        rows.append(SoloRow(sysid, len(tags), float(np.sqrt(np.mean(own**2))),
                            float(np.sqrt(np.mean(fused**2))), pairs))
    return tuple(rows)


def landmark_rows(
    build: WorldBuild,
    solo: Mapping[int, Mapping[int, np.ndarray]],
    truth_tags_m: Mapping[int, np.ndarray] | None,
) -> tuple[LandmarkRow, ...]:
    rows = []
    for tag_id, lm in sorted(build.world.landmarks.items()):
        err = best = None
        best_drone = None
        seen_by = tuple(s for s, est in sorted(solo.items()) if tag_id in est)
        if truth_tags_m is not None and tag_id in truth_tags_m:
            truth = np.asarray(truth_tags_m[tag_id])
            err = float(np.linalg.norm(lm.position_m - truth))
            for sysid in seen_by:
                e = float(np.linalg.norm(solo[sysid][tag_id] - truth))
                if best is None or e < best:
                    best, best_drone = e, sysid
        rows.append(LandmarkRow(tag_id, err, lm.sigma_m, lm.n_accepted, lm.n_rejected, best,
                                best_drone, seen_by, lm.rule))
    return tuple(rows)
