"""Sub-pixel refinement of a tag's corners from its four straight outer edges.

Why: cv2.aruco's CORNER_REFINE_SUBPIX (cornerSubPix) pulls the corners of a blurred
square 0.15-0.5 px inwards on the rendered test images (the apex is rounded, and the
window sees the data bits); over the whole square this shrinks the tag by up to 5 % at
the ranges a survey drone flies, a range bias far larger than the noise. CORNER_REFINE_APRILTAG is
unbiased once its half-pixel offset is removed, but 50-100x slower on a 640x480 frame.

How: along each side, away from the corners, the intensity profile across the edge is
sampled (bilinear) from the centre of the black border cell to the centre of the white
quiet-zone cell; the edge is where it crosses halfway between those two levels, which
is exact for a straight step edge under any symmetric blur (optics, pixel area). A
least-squares line through those points per side, and the corners are the
intersections of adjacent lines. With lens distortion the edge points are undistorted
first (edges are straight only in the ideal pinhole image). If a side has too few
usable points, or a corner moves by more than the profile's half-width, it returns None.
"""

from __future__ import annotations

import cv2
import numpy as np

_BLACK_SQUARE_CELLS = 8  # 36h11: 6 data cells + 1 black border cell each side
_MIN_CELL_PX = 1.2  # below this the border cell is too thin to sample across
_STEP_PX = 0.25
_MIN_CONTRAST = 12.0  # grey levels between border and quiet zone
_T_RANGE = (0.15, 0.85)  # part of each side used (stays > 1 cell from the corners)
_MAX_PASSES = 4
_FIRST_HALF_CELLS = 0.75  # the first pass starts from aruco's corners, up to ~0.5 px off
_CONVERGED_PX = 0.01


def _fit_line(points: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Total least squares line n . x = c through (M,2) points, one outlier pass."""
    for _ in range(2):
        if points.shape[0] < 3:
            return None
        centre = points.mean(axis=0)
        _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
        normal = vt[1]
        resid = (points - centre) @ normal
        keep = np.abs(resid) <= max(0.5, 3.0 * float(np.std(resid)))
        if keep.all():
            break
        points = points[keep]
    return normal, float(normal @ centre)


def _intersect(l1: tuple[np.ndarray, float], l2: tuple[np.ndarray, float]) -> np.ndarray | None:
    a = np.stack([l1[0], l2[0]])
    if abs(np.linalg.det(a)) < 1e-6:
        return None
    return np.linalg.solve(a, np.array([l1[1], l2[1]]))


def _refine_once(
    gray: np.ndarray,
    corners_px: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None,
    half_cells: float,
) -> np.ndarray | None:
    """One pass of refine_corners, profiles +-half_cells wide; ideal-frame corners or None."""
    corners = np.asarray(corners_px, dtype=np.float64)
    sides = np.roll(corners, -1, axis=0) - corners
    lengths = np.linalg.norm(sides, axis=1)
    cell_px = float(lengths.mean()) / _BLACK_SQUARE_CELLS
    if cell_px < _MIN_CELL_PX or lengths.min() < 0.5 * lengths.max():
        return None
    centre = corners.mean(axis=0)
    half = half_cells * cell_px
    offsets = np.arange(-half, half + 1e-9, _STEP_PX)
    n_samples = max(6, int(lengths.max() * (_T_RANGE[1] - _T_RANGE[0])))
    ts = np.linspace(_T_RANGE[0], _T_RANGE[1], n_samples)

    # 1. Sample points of all four sides in one remap: (4, n_samples, n_offsets, 2).
    dirs = sides / lengths[:, None]
    normals = np.stack([dirs[:, 1], -dirs[:, 0]], axis=1)
    mids = corners + 0.5 * sides
    flip = np.einsum("ij,ij->i", normals, mids - centre) < 0.0
    normals[flip] *= -1.0  # outward
    base = corners[:, None, :] + ts[None, :, None] * sides[:, None, :]
    pts = base[:, :, None, :] + offsets[None, None, :, None] * normals[:, None, None, :]
    flat = pts.reshape(-1, 2).astype(np.float32)
    profile = cv2.remap(
        gray,
        flat[:, 0].reshape(1, -1),
        flat[:, 1].reshape(1, -1),
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    prof = profile.reshape(4, n_samples, offsets.size).astype(np.float64)

    # 2. Half-level crossing of each profile, dark (inside) -> light (outside).
    n_in = offsets.size // 2
    dark = prof[:, :, :n_in].min(axis=2)
    light = prof[:, :, -n_in:].max(axis=2)
    level = 0.5 * (dark + light)
    above = prof >= level[:, :, None]
    first = np.argmax(above, axis=2)  # first sample at or above the level
    ok = (light - dark >= _MIN_CONTRAST) & (first > 0)
    # The profile must stay above the level after crossing (a single clean step).
    idx = np.arange(offsets.size)[None, None, :]
    clean = np.all(above | (idx < first[:, :, None]), axis=2)
    ok &= clean
    k = np.clip(first, 1, offsets.size - 1)
    lo = np.take_along_axis(prof, (k - 1)[:, :, None], axis=2)[:, :, 0]
    hi = np.take_along_axis(prof, k[:, :, None], axis=2)[:, :, 0]
    frac = np.where(hi > lo, (level - lo) / np.maximum(hi - lo, 1e-9), 0.5)
    s_edge = offsets[k - 1] + frac * _STEP_PX
    edge_pts = base + s_edge[:, :, None] * normals[:, None, :]

    # 3. Undistort, fit a line per side, intersect neighbours.
    if dist_coeffs is not None:
        und = cv2.undistortPoints(
            edge_pts.reshape(-1, 1, 2), camera_matrix, dist_coeffs, P=camera_matrix
        )
        edge_pts = und.reshape(4, n_samples, 2)
        start = cv2.undistortPoints(
            corners.reshape(-1, 1, 2), camera_matrix, dist_coeffs, P=camera_matrix
        ).reshape(4, 2)
    else:
        start = corners
    lines = []
    for i in range(4):
        line = _fit_line(edge_pts[i][ok[i]])
        if line is None:
            return None
        lines.append(line)
    refined = np.empty((4, 2))
    for i in range(4):
        point = _intersect(lines[i - 1], lines[i])  # corner i joins sides i-1 and i
        if point is None:
            return None
        refined[i] = point
    if np.max(np.linalg.norm(refined - start, axis=1)) > half:
        return None
    return refined


def refine_corners(
    gray: np.ndarray,
    corners_px: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None,
) -> np.ndarray | None:
    """(4,2) corners in the ideal (undistorted) pixel frame, or None when not refinable.

    gray: (H,W) uint8 image; corners_px: (4,2) black-square corners in image order as
    aruco returns them; dist_coeffs None for an undistorted camera. The profiles are
    centred on the current edge estimate, so the pass is repeated from its own output
    (up to _MAX_PASSES) until the corners move less than _CONVERGED_PX.
    """
    start = np.asarray(corners_px, dtype=np.float64)
    current = start
    refined: np.ndarray | None = None
    for k in range(_MAX_PASSES):
        half_cells = _FIRST_HALF_CELLS if k == 0 else 0.5
        ideal = _refine_once(gray, current, camera_matrix, dist_coeffs, half_cells)
        if ideal is None:
            return refined
        moved = refined is not None and float(np.max(np.abs(ideal - refined))) < _CONVERGED_PX
        refined = ideal
        if moved:
            break
        current = (
            ideal if dist_coeffs is None else distort_pixels(ideal, camera_matrix, dist_coeffs)
        )
    return refined


def distort_pixels(ideal_px: np.ndarray, camera_matrix: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(N,2) ideal pinhole pixels -> (N,2) pixels of the distorted image."""
    k = camera_matrix
    norm = np.column_stack(
        [
            (ideal_px[:, 0] - k[0, 2]) / k[0, 0],
            (ideal_px[:, 1] - k[1, 2]) / k[1, 1],
            np.ones(ideal_px.shape[0]),
        ]
    )
    uv, _ = cv2.projectPoints(norm, np.zeros(3), np.zeros(3), k, dist)
    return uv.reshape(-1, 2)
