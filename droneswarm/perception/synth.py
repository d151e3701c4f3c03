"""Synthetic camera images of AprilTags on the ground, for sitl's "render" camera mode.

`render_view` draws what a camera at `world_from_camera` sees: a flat grey ground and
each tag as cv2.aruco.generateImageMarker's image (black border and bits) inside a white
quiet border one cell wide, warped into the image by the exact homography of its
corners (a plane maps to the image by a homography, so the geometry is exact up to
resampling). Then an optional optical blur and Gaussian pixel noise. The real detector
(detector.py) then runs on that image, so the whole chain is exercised.

Frames: the world is NED metres. A tag frame has x to the right of the marker image,
y to its top and z out of its face (OpenCV's marker convention, which solvePnP's
SOLVEPNP_IPPE_SQUARE uses too). A tag lying on the ground faces up: its z is -z_NED;
`ground_tag_pose` builds that pose. `size_m` is the edge of the black square, as in
AprilTag and OpenCV (the quiet border is outside it).

Sampling: each tag is warped into its bounding box at 3x3 sub-pixels per pixel, from a
marker image whose cell size matches that sub-pixel grid, and each block of 3x3 is
averaged into one pixel (a sensor integrates over its pixel's area; drawing straight at
pixel resolution leaves phase-dependent edge errors of ~0.1 px on axis-aligned tags).
A 640x480 frame with a dozen tags renders in a few milliseconds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from droneswarm.perception._checks import finite_float, positive_float, rigid_transform
from droneswarm.perception.camera import PinholeCamera
from droneswarm.perception.errors import PerceptionError

APRILTAG_36H11_COUNT = 587  # ids 0..586
TAG_DARK_GRAY = 25  # printed black under daylight, not a saturated 0
TAG_LIGHT_GRAY = 230  # printed white
_NEAR_M = 0.05  # tags with a corner nearer than this to the lens plane are not drawn
_QUIET_CELLS = 1  # white quiet border around the black square, in cells
_MAX_CELL_PX = 48
_SUPERSAMPLE = 3  # sub-pixels per pixel and axis while drawing a tag


@dataclass(frozen=True, eq=False)
class TagPlacement:
    """One AprilTag 36h11 in the world: id, (4,4) world_from_tag pose, black-square edge."""

    tag_id: int
    world_from_tag: np.ndarray
    size_m: float

    def __post_init__(self) -> None:
        if isinstance(self.tag_id, bool) or int(self.tag_id) != self.tag_id:
            raise PerceptionError(f"tag_id: must be an integer, got {self.tag_id!r}")
        if not 0 <= int(self.tag_id) < APRILTAG_36H11_COUNT:
            raise PerceptionError(
                f"tag_id: {self.tag_id} is outside AprilTag 36h11 ids 0..{APRILTAG_36H11_COUNT - 1}"
            )
        pose = rigid_transform("world_from_tag", self.world_from_tag).copy()
        pose.setflags(write=False)
        object.__setattr__(self, "tag_id", int(self.tag_id))
        object.__setattr__(self, "world_from_tag", pose)
        object.__setattr__(self, "size_m", positive_float("size_m", self.size_m))

    @property
    def position_m(self) -> np.ndarray:
        """(3,) tag centre in the world frame."""
        return self.world_from_tag[:3, 3].copy()


def ground_tag_pose(
    north_m: float, east_m: float, down_m: float = 0.0, yaw_rad: float = 0.0
) -> np.ndarray:
    """(4,4) world_from_tag for a tag lying flat, face up, its marker top pointing at yaw.

    yaw_rad = 0: marker top to the north, marker right to the east (a drone heading north
    sees it upright). Tag z = (0, 0, -1) in NED.
    """
    yaw = finite_float("yaw_rad", yaw_rad)
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.eye(4)
    pose[:3, 0] = (-s, c, 0.0)  # tag x (marker right)
    pose[:3, 1] = (c, s, 0.0)  # tag y (marker top)
    pose[:3, 2] = (0.0, 0.0, -1.0)  # tag z (out of the face, up)
    pose[:3, 3] = (
        finite_float("north_m", north_m),
        finite_float("east_m", east_m),
        finite_float("down_m", down_m),
    )
    return pose


@functools.lru_cache(maxsize=4096)
def _marker_image(tag_id: int, cell_px: int) -> np.ndarray:
    """Marker with its quiet border, (n*cell_px, n*cell_px) uint8, n = 6 + 2 + 2 cells."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    cells = dictionary.markerSize + 2
    marker = cv2.aruco.generateImageMarker(dictionary, tag_id, cells * cell_px, borderBits=1)
    pad = _QUIET_CELLS * cell_px
    marker = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    lut = np.where(np.arange(256) >= 128, TAG_LIGHT_GRAY, TAG_DARK_GRAY).astype(np.uint8)
    out = cv2.LUT(marker, lut)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=8)
def _ideal_from_distorted(camera: PinholeCamera) -> np.ndarray:
    """(H, W, 2) float32: the undistorted pixel coordinates of every distorted pixel."""
    u, v = np.meshgrid(
        np.arange(camera.width_px, dtype=np.float64), np.arange(camera.height_px, dtype=np.float64)
    )
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    ideal = cv2.undistortPoints(pts, camera.matrix, camera.dist_array, P=camera.matrix)
    out = ideal.reshape(camera.height_px, camera.width_px, 2).astype(np.float32)
    out.setflags(write=False)
    return out


def _ideal_project(camera: PinholeCamera, points_cam_m: np.ndarray) -> np.ndarray:
    """(N,3) -> (N,2) pinhole projection without distortion."""
    return np.stack(
        [
            camera.fx_px * points_cam_m[:, 0] / points_cam_m[:, 2] + camera.cx_px,
            camera.fy_px * points_cam_m[:, 1] / points_cam_m[:, 2] + camera.cy_px,
        ],
        axis=1,
    )


def _draw_tag(
    image: np.ndarray, camera: PinholeCamera, camera_from_tag: np.ndarray, tag: TagPlacement
) -> None:
    """Warp one tag into `image` in place (nothing if it is behind or outside the view)."""
    dictionary_cells = 6 + 2  # 36h11 data bits + black border, per side
    n_cells = dictionary_cells + 2 * _QUIET_CELLS
    half_m = 0.5 * tag.size_m * n_cells / dictionary_cells
    # Outer corners of the quiet border in marker-image order: TL, TR, BR, BL.
    corners_tag = half_m * np.array(
        [[-1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [-1.0, -1.0, 0.0]]
    )
    rot, trans = camera_from_tag[:3, :3], camera_from_tag[:3, 3]
    if float(trans @ rot[:, 2]) >= 0.0:
        return  # seen from behind (or edge-on)
    corners_cam = corners_tag @ rot.T + trans
    if np.any(corners_cam[:, 2] < _NEAR_M):
        return
    ideal = _ideal_project(camera, corners_cam)
    side_px = float(np.max(np.linalg.norm(ideal - np.roll(ideal, 1, axis=0), axis=1)))
    cell_px = int(min(_MAX_CELL_PX, max(1, round(_SUPERSAMPLE * side_px / n_cells))))
    marker = _marker_image(tag.tag_id, cell_px)
    n_px = marker.shape[0]
    src = np.array(
        [[-0.5, -0.5], [n_px - 0.5, -0.5], [n_px - 0.5, n_px - 0.5], [-0.5, n_px - 0.5]],
        dtype=np.float32,
    )
    if camera.is_distorted:
        edge = np.linspace(0.0, 1.0, 9)[:-1, None]
        outline_tag = np.concatenate(
            [corners_tag[i] + edge * (corners_tag[(i + 1) % 4] - corners_tag[i]) for i in range(4)]
        )
        outline = camera.project(outline_tag @ rot.T + trans)
        margin = 2.0
    else:
        outline, margin = ideal, 1.0
    x0 = max(0, int(math.floor(outline[:, 0].min() - margin)))
    y0 = max(0, int(math.floor(outline[:, 1].min() - margin)))
    x1 = min(camera.width_px, int(math.ceil(outline[:, 0].max() + margin)) + 1)
    y1 = min(camera.height_px, int(math.ceil(outline[:, 1].max() + margin)) + 1)
    if x1 <= x0 or y1 <= y0:
        return
    # Draw into a supersampled copy of the box, then average each ss x ss block back into
    # one pixel: a sensor integrates light over its pixel area (no pixel-locked edges).
    ss = _SUPERSAMPLE
    w, h = x1 - x0, y1 - y0
    canvas = cv2.resize(image[y0:y1, x0:x1], (w * ss, h * ss), interpolation=cv2.INTER_NEAREST)
    if not camera.is_distorted:
        dst = ((ideal - (x0, y0) + 0.5) * ss - 0.5).astype(np.float32)
        homography = cv2.getPerspectiveTransform(src, dst)
        cv2.warpPerspective(
            marker,
            homography,
            (w * ss, h * ss),
            dst=canvas,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_TRANSPARENT,
        )
    else:
        # Distorted camera: distorted pixel -> ideal pixel (cached map) -> marker pixel.
        gx, gy = np.meshgrid(
            (x0 - 0.5 + (np.arange(w * ss) + 0.5) / ss).astype(np.float32),
            (y0 - 0.5 + (np.arange(h * ss) + 0.5) / ss).astype(np.float32),
        )
        ideal_map = cv2.remap(
            _ideal_from_distorted(camera), gx, gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        src_from_ideal = cv2.getPerspectiveTransform(ideal.astype(np.float32), src)
        maps = cv2.perspectiveTransform(ideal_map.reshape(-1, 1, 2), src_from_ideal)
        maps = maps.reshape(h * ss, w * ss, 2)
        cv2.remap(
            marker,
            maps[..., 0],
            maps[..., 1],
            interpolation=cv2.INTER_LINEAR,
            dst=canvas,
            borderMode=cv2.BORDER_TRANSPARENT,
        )
    image[y0:y1, x0:x1] = cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA)


def render_view(
    camera: PinholeCamera,
    world_from_camera: np.ndarray,
    tags: Sequence[TagPlacement],
    *,
    ground_gray: int = 128,
    rng: np.random.Generator | None = None,
    pixel_noise_std: float = 2.0,
    blur_sigma_px: float = 0.6,
) -> np.ndarray:
    """The (height_px, width_px) uint8 grey image the camera sees.

    world_from_camera: (4,4) camera pose in the world (camera frame = OpenCV, see
    camera.py). Tags are drawn far to near, so a nearer tag covers a farther one.
    `blur_sigma_px` > 0 applies a Gaussian optical blur; Gaussian noise of
    `pixel_noise_std` grey levels is added only when `rng` is given (seeded -> repeatable).
    """
    if not isinstance(camera, PinholeCamera):
        raise PerceptionError(f"camera: expected a PinholeCamera, got {type(camera).__name__}")
    world_from_cam = rigid_transform("world_from_camera", world_from_camera)
    gray = int(ground_gray)
    if not 0 <= gray <= 255:
        raise PerceptionError(f"ground_gray: must be in 0..255, got {ground_gray!r}")
    noise_std = finite_float("pixel_noise_std", pixel_noise_std, min_value=0.0)
    blur = finite_float("blur_sigma_px", blur_sigma_px, min_value=0.0)
    if rng is not None and not isinstance(rng, np.random.Generator):
        raise PerceptionError(f"rng: expected a numpy Generator or None, got {type(rng).__name__}")
    for i, tag in enumerate(tags):
        if not isinstance(tag, TagPlacement):
            raise PerceptionError(f"tags[{i}]: expected a TagPlacement, got {type(tag).__name__}")

    image: np.ndarray = np.full((camera.height_px, camera.width_px), gray, dtype=np.uint8)
    cam_from_world = np.linalg.inv(world_from_cam)
    poses = [cam_from_world @ tag.world_from_tag for tag in tags]
    order = sorted(range(len(poses)), key=lambda k: -float(np.linalg.norm(poses[k][:3, 3])))
    for k in order:
        _draw_tag(image, camera, poses[k], tags[k])
    if blur > 0.0:
        image = cv2.GaussianBlur(image, (0, 0), blur)
    if rng is not None and noise_std > 0.0:
        image = _add_gaussian_noise(image, noise_std, rng)
    return image


@functools.lru_cache(maxsize=32)
def _noise_tables(std: float) -> tuple[np.ndarray, np.ndarray]:
    """(256,) uint8 tables: the positive and negative parts of rounded N(0, std^2) noise."""
    from scipy.special import ndtri

    quantiles = ndtri((np.arange(256, dtype=np.float64) + 0.5) / 256.0) * std
    noise = np.clip(np.rint(quantiles), -255, 255)
    return np.maximum(noise, 0).astype(np.uint8), np.maximum(-noise, 0).astype(np.uint8)


def _add_gaussian_noise(image: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """clip(image + round(N(0, std^2))) per pixel, as uint8.

    Each pixel draws one random byte and maps it through the normal's quantile table
    (256 equal-probability levels: the tails are cut at 2.9 sigma, the std is ~2 % low),
    then two saturating uint8 adds: about ten times faster than rng.standard_normal
    over a whole frame, and still a pure function of the rng's state.
    """
    bits = np.frombuffer(rng.bytes(image.size), dtype=np.uint8).reshape(image.shape)
    positive, negative = _noise_tables(float(std))
    return cv2.subtract(cv2.add(image, cv2.LUT(bits, positive)), cv2.LUT(bits, negative))
