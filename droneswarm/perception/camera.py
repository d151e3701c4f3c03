"""The pinhole camera model droneswarm renders with and detects with.

Camera frame = OpenCV: x right in the image, y down in the image, z forward (out of the
lens). Pixel coordinates put the centre of pixel (0, 0) at (0.0, 0.0), as OpenCV does,
so the image spans [-0.5, width_px - 0.5] and a centred principal point is
((width_px - 1) / 2, (height_px - 1) / 2). Distortion coefficients, when given, are
OpenCV's (k1, k2, p1, p2[, k3[, ...]]).

The drones carry a downward camera mounted so that the top of the image points to the
nose. `BODY_FROM_CAMERA_DOWN` rotates camera-frame vectors into body FRD (x forward,
y right, z down):
    camera z (optical axis)  = body  z (down)
    camera y (image down)    = body -x (image top is forward)
    camera x (image right)   = body  y (right)
so a point straight below the drone is (0, 0, alt) in both frames, and one ahead of the
drone shows in the upper half of the image.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from droneswarm.perception._checks import float_array, positive_float, rigid_transform
from droneswarm.perception.errors import PerceptionError

# Columns are the camera axes written in body FRD (see the module docstring).
BODY_FROM_CAMERA_DOWN: np.ndarray = np.array(
    [
        [0.0, -1.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
)
BODY_FROM_CAMERA_DOWN.setflags(write=False)

_DIST_LENGTHS = (4, 5, 8, 12, 14)


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics of one camera; hashable (distortion is stored as a tuple of floats)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    dist_coeffs: tuple[float, ...] | Sequence[float] | np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value <= 0:
                raise PerceptionError(f"{name}: must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("fx_px", "fy_px"):
            object.__setattr__(self, name, positive_float(name, getattr(self, name)))
        for name in ("cx_px", "cy_px"):
            object.__setattr__(self, name, float(float_array(name, getattr(self, name), ())))
        if self.dist_coeffs is not None:
            d = float_array("dist_coeffs", self.dist_coeffs, (None,))
            if d.size not in _DIST_LENGTHS:
                raise PerceptionError(
                    f"dist_coeffs: expected {_DIST_LENGTHS} coefficients, got {d.size}"
                )
            coeffs = tuple(float(x) for x in d)
            object.__setattr__(self, "dist_coeffs", coeffs if any(coeffs) else None)

    @classmethod
    def from_hfov(cls, width_px: int, height_px: int, hfov_deg: float) -> PinholeCamera:
        """Square pixels, centred principal point, no distortion, given horizontal FOV."""
        hfov = positive_float("hfov_deg", hfov_deg)
        if hfov >= 180.0:
            raise PerceptionError(f"hfov_deg: must be < 180, got {hfov}")
        if int(width_px) != width_px or width_px <= 0:
            raise PerceptionError(f"width_px: must be a positive integer, got {width_px!r}")
        f_px = (width_px / 2.0) / math.tan(math.radians(hfov) / 2.0)
        return cls(width_px, height_px, f_px, f_px, (width_px - 1) / 2.0, (height_px - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """(3,3) intrinsic matrix K."""
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )

    @property
    def dist_array(self) -> np.ndarray:
        """(K,) distortion coefficients for OpenCV calls (five zeros when undistorted)."""
        if self.dist_coeffs is None:
            return np.zeros(5)
        return np.asarray(self.dist_coeffs, dtype=np.float64)

    @property
    def is_distorted(self) -> bool:
        return self.dist_coeffs is not None

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width_px / (2.0 * self.fx_px)))

    def project(self, points_cam_m: np.ndarray) -> np.ndarray:
        """(N,3) camera-frame points -> (N,2) pixel coordinates; NaN rows for z <= 0."""
        pts = float_array("points_cam_m", points_cam_m, (None, 3))
        out = np.full((pts.shape[0], 2), np.nan)
        front = pts[:, 2] > 0.0
        if not np.any(front):
            return out
        p = pts[front]
        if self.dist_coeffs is None:
            out[front, 0] = self.fx_px * p[:, 0] / p[:, 2] + self.cx_px
            out[front, 1] = self.fy_px * p[:, 1] / p[:, 2] + self.cy_px
        else:
            uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), self.matrix, self.dist_array)
            out[front] = uv.reshape(-1, 2)
        return out

    def in_view(self, points_cam_m: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """(N,) bool: in front of the lens and inside the image, `margin_px` from its edges."""
        uv = self.project(points_cam_m)
        with np.errstate(invalid="ignore"):
            return (
                np.isfinite(uv[:, 0])
                & (uv[:, 0] >= -0.5 + margin_px)
                & (uv[:, 0] <= self.width_px - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px)
                & (uv[:, 1] <= self.height_px - 0.5 - margin_px)
            )

    def footprint_m(self, altitude_m: float) -> tuple[float, float]:
        """(width_m, height_m) of the ground seen straight down from `altitude_m`."""
        alt = positive_float("altitude_m", altitude_m)
        return (self.width_px * alt / self.fx_px, self.height_px * alt / self.fy_px)


def camera_pose_world(
    world_from_body: np.ndarray,
    body_from_camera: np.ndarray | None = None,
) -> np.ndarray:
    """(4,4) world_from_camera for a camera on a body at (4,4) `world_from_body`.

    `body_from_camera` (4,4) defaults to the downward camera at the body origin
    (rotation BODY_FROM_CAMERA_DOWN, no lever arm).
    """
    wb = rigid_transform("world_from_body", world_from_body)
    if body_from_camera is None:
        bc = np.eye(4)
        bc[:3, :3] = BODY_FROM_CAMERA_DOWN
    else:
        bc = rigid_transform("body_from_camera", body_from_camera)
    return wb @ bc
