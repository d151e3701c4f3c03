"""How uncertain a tag detection's position is: a first-order model of the PnP error.

A tag at range r (metres, lens to tag centre) with black-square edge s, seen by a camera
of focal length f (pixels), whose four detected corners each carry an error of sigma
pixels (per image axis):
    lateral std (across the line of sight) = LATERAL_GAIN * r * sigma / f
        the centre is the mean of four corners (sigma / 2 pixels), one pixel spans r / f
        metres there: LATERAL_GAIN = 1/2;
    depth std (along the line of sight)    = DEPTH_GAIN * r^2 * sigma / (f * s)
        range comes from the apparent size f s / r pixels, d r / d size = r^2 / (f s);
        the scale of a square fitted to four corners has std sigma / sqrt(2):
        DEPTH_GAIN = 1/sqrt(2).
The covariance is diag(lateral^2, lateral^2, depth^2) in a frame whose z is the line of
sight, rotated into the camera frame; `position_std_m` returns the square roots of its
diagonal (per camera axis), `position_cov_m2` the whole (3,3) matrix.

What sigma is: for a real camera, its measured corner noise (DEFAULT_PIXEL_STD_PX is a
cautious guess for a calibrated global-shutter camera without motion blur). For sitl's
rendered images, `rendered_corner_std_px(tag_px)` is the corner error this detector
makes there, fitted on renders (2 grey levels of noise, 0.6 px blur) of 13-80 px tags:
0.02 px + 0.07 px * (20 / tag_px)^3, steep below ~20 px, where a cell is under 2.5 px.
Measured over the whole chain (tests/perception/test_noise.py, seeded Monte
Carlo, 80 frames per point), the observed spread over the predicted one is 0.5-1.0
for 14-30 px tags, laterally and in depth, whether the tag's edges run along the pixel
grid or at a slant; above 30 px the 0.02 px floor makes it cautious (0.3-0.6), on
purpose: the floor absorbs the sub-pixel-phase error of grid-aligned edges (edges.py),
and an over-confident model is the failure that matters (fusion would reject good
observations).
"""

from __future__ import annotations

import math

import numpy as np

from droneswarm.perception._checks import float_array, positive_float
from droneswarm.perception.camera import PinholeCamera
from droneswarm.perception.errors import PerceptionError

LATERAL_GAIN = 0.5
DEPTH_GAIN = 1.0 / math.sqrt(2.0)
DEFAULT_PIXEL_STD_PX = 0.2
# rendered_corner_std_px = floor + knee_std * (knee_px / tag_px)^3, fitted on renders
_RENDER_FLOOR_PX = 0.02
_RENDER_KNEE_STD_PX = 0.07
_RENDER_KNEE_PX = 20.0


def rendered_corner_std_px(tag_px: float) -> float:
    """Corner std (pixels) of detect_tags on render_view images of a tag `tag_px` wide."""
    size_px = positive_float("tag_px", tag_px)
    return _RENDER_FLOOR_PX + _RENDER_KNEE_STD_PX * (_RENDER_KNEE_PX / size_px) ** 3


def apparent_size_px(position_cam_m: np.ndarray, camera: PinholeCamera, tag_size_m: float) -> float:
    """Black-square edge in pixels of a tag at (3,) position_cam_m: f s / range."""
    p = float_array("position_cam_m", position_cam_m, (3,))
    size = positive_float("tag_size_m", tag_size_m)
    range_m = float(np.linalg.norm(p))
    if range_m <= 0.0:
        raise PerceptionError("position_cam_m: the tag is at the lens")
    return 0.5 * (camera.fx_px + camera.fy_px) * size / range_m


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
    lateral_m = LATERAL_GAIN * range_m * sigma / f_px
    depth_m = DEPTH_GAIN * range_m**2 * sigma / (f_px * size)
    ray = p / range_m
    along = np.outer(ray, ray)
    return lateral_m**2 * (np.eye(3) - along) + depth_m**2 * along


def position_std_m(
    position_cam_m: np.ndarray, camera: PinholeCamera, pixel_std_px: float, tag_size_m: float
) -> np.ndarray:
    """(3,) std of a detection's position along the camera x, y, z axes (metres)."""
    cov = position_cov_m2(position_cam_m, camera, pixel_std_px, tag_size_m)
    return np.sqrt(np.diag(cov))
