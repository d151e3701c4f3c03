"""How uncertain a tag detection's position is: a first-order model of the PnP error.

A tag at range r (metres, lens to tag centre) with black-square edge s, seen by a camera
of focal length f (pixels), whose image features carry an effective noise of sigma
pixels:
    lateral std (across the line of sight) = r * sigma / f
        the centre moves sigma pixels, one pixel spans r / f metres there;
    depth std (along the line of sight)    = r^2 * sigma / (f * s)
        range comes from the apparent size f s / r pixels, d r / d size = r^2 / (f s).
The covariance is diag(lateral^2, lateral^2, depth^2) in a frame whose z is the line of
sight, rotated into the camera frame; `position_std_m` returns the square roots of its
diagonal (per camera axis), `position_cov_m2` the whole (3,3) matrix.

`sigma` is an effective value for the centre and the size, not one corner's error (four
corners average, and the depth uses the whole outline). DEFAULT_PIXEL_STD_PX was fitted to
the detector's errors on rendered images (tests/perception/test_noise.py measures the
ratio of observed to predicted spread and checks it stays within a factor of two).
"""

from __future__ import annotations

import numpy as np

from droneswarm.perception._checks import float_array, positive_float
from droneswarm.perception.camera import PinholeCamera
from droneswarm.perception.errors import PerceptionError

DEFAULT_PIXEL_STD_PX = 0.3


def position_cov_m2(
    position_cam_m: np.ndarray, camera: PinholeCamera, pixel_std_px: float, tag_size_m: float
) -> np.ndarray:
    """(3,3) covariance of a detection at (3,) position_cam_m, in the camera frame."""
    p = float_array("position_cam_m", position_cam_m, (3,))
    if not isinstance(camera, PinholeCamera):
        raise PerceptionError(f"camera: expected a PinholeCamera, got {type(camera).__name__}")
    sigma = positive_float("pixel_std_px", pixel_std_px)
    size = positive_float("tag_size_m", tag_size_m)
    range_m = float(np.linalg.norm(p))
    if range_m <= 0.0 or p[2] <= 0.0:
        raise PerceptionError(f"position_cam_m: must be in front of the lens, got {p}")
    f_px = 0.5 * (camera.fx_px + camera.fy_px)
    lateral_m = range_m * sigma / f_px
    depth_m = range_m**2 * sigma / (f_px * size)
    ray = p / range_m
    along = np.outer(ray, ray)
    return lateral_m**2 * (np.eye(3) - along) + depth_m**2 * along


def position_std_m(
    position_cam_m: np.ndarray, camera: PinholeCamera, pixel_std_px: float, tag_size_m: float
) -> np.ndarray:
    """(3,) std of a detection's position along the camera x, y, z axes (metres)."""
    cov = position_cov_m2(position_cam_m, camera, pixel_std_px, tag_size_m)
    return np.sqrt(np.diag(cov))
