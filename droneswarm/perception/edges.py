"""Sub-pixel refinement of tag corners from their four straight outer edges.

Why: cv2.aruco's CORNER_REFINE_SUBPIX (cornerSubPix) leaves the corners of a blurred
square 0.15-0.5 px inside it on the rendered test images (the apex is rounded, and the
window sees the data bits); over the whole square this shrinks the tag by up to 5 % at
the ranges a survey drone flies: a range bias far larger than the noise.
CORNER_REFINE_APRILTAG is unbiased once its half-pixel offset is removed, but 50-100x
slower on a 640x480 frame.

How: along each side, away from the corners, the intensity profile across the edge is
sampled (bilinear) over a window from inside the black border cell to inside the white
quiet-zone cell, and an edge point found on it in one of two ways:
- area method (cells >= 3 px, once the window is centred): for a step from level d to
  level l at e, the integral of (I - d) / (l - d) over a window [a, b] is b - e,
  whatever the symmetric blur and the pixel phase. (The half-level crossing of the
  interpolated profile is off by up to 0.1 px on an edge aligned with the pixel grid,
  and all such edges of a tag err together.)
- half-level crossing (small cells, and the first pass, whose window may overhang the
  one-cell plateaus), with its level corrected for the blur of the data bit and the
  ground one cell further out (see _by_crossing).
A least-squares line through those points per side, and the corners are the
intersections of adjacent lines. The window is centred on the current estimate, so the
pass repeats from its own output until the corners settle. With lens distortion the
edge points are undistorted first (edges are straight only in the ideal pinhole image).
A tag whose sides have too few usable points, whose corners jump by more than a cell,
or that has not settled after a few passes, is not refined. All tags of a frame go
through one set of array operations, so the cost hardly grows with the number of tags.

Residual error on render_view images: ~0.002 px on tags at a slant to the pixel grid;
up to ~0.035 px (inwards, depending on the sub-pixel phase) on tags aligned with it,
where the 1-cell quiet zone's far edge tilts the light level; noise.py's floor covers it.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.special import ndtr

_BLACK_SQUARE_CELLS = 8  # 36h11: 6 data cells + 1 black border cell each side
_MIN_CELL_PX = 1.2  # below this the border cell is too thin to sample across
_MAX_HALF_PX = 3.0  # window half-width cap (big tags: the edge blur is a few px at most)
_N_OFFSETS = 25  # samples across an edge (odd: one at the window centre)
_N_LEVEL = 3  # samples at each end of the window that give the dark and light levels
_N_ALONG = 32  # samples along a side
_T_RANGE = (0.15, 0.85)  # part of each side used (stays > 1 cell from the corners)
_MIN_CONTRAST = 12.0  # grey levels between border and quiet zone
_FIRST_HALF_CELLS = 0.75  # the first pass starts from aruco's corners, up to ~0.5 px off
_HALF_CELLS = 0.5
_MAX_PASSES = 6
_SLOPE_HALF_STEPS = 2
_TAIL_GAIN = 2.0  # the first-order tail model under-corrects by half: fitted on renders
_NEIGHBOUR_CELLS = 1.5  # where the data-bit and ground levels are read
_NEXT = np.array([1, 2, 3, 0])  # corner i+1 (mod 4)
_PREV = np.array([3, 0, 1, 2])  # corner i-1 (mod 4)
_AREA_MIN_CELL_PX = 3.0  # smaller cells use the half-level crossing
_CONVERGED_PX = 0.02  # stop iterating a tag once no corner moves more than this
_SETTLED_PX = 0.05  # a tag still moving more than this after _MAX_PASSES is dropped


def _fit_lines(
    points: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total least squares lines n . x = c through (T,4,M,2) points, (T,4,M) 0/1 weights.

    Closed form per side (principal axis of the 2x2 scatter), then one pass that drops
    points more than max(0.5 px, 3 std) off the line and refits. Returns (T,4,2) unit
    normals, (T,4) offsets and a (T,) mask of tags whose sides all kept >= 3 points.
    """
    w = weights.astype(np.float64)
    for _ in range(2):
        count = np.maximum(w.sum(axis=2), 1e-9)
        centre = np.einsum("tsm,tsmk->tsk", w, points) / count[..., None]
        d = points - centre[:, :, None, :]
        sxx = np.einsum("tsm,tsm->ts", w, d[..., 0] ** 2)
        syy = np.einsum("tsm,tsm->ts", w, d[..., 1] ** 2)
        sxy = np.einsum("tsm,tsm->ts", w, d[..., 0] * d[..., 1])
        theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of the major axis
        normals = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
        resid = np.einsum("tsmk,tsk->tsm", d, normals)
        std = np.sqrt(np.einsum("tsm,tsm->ts", w, resid**2) / count)
        keep = w * (np.abs(resid) <= np.maximum(0.5, 3.0 * std)[..., None])
        if np.array_equal(keep, w):
            break
        w = keep
    good = np.all(w.sum(axis=2) >= 3, axis=1)
    return normals, np.einsum("tsk,tsk->ts", normals, centre), good


def _intersections(normals: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T,4,2) corners i = side i-1 x side i, and a (T,) mask of non-parallel ones."""
    n1, c1 = normals[:, _PREV], offsets[:, _PREV]
    det = n1[..., 0] * normals[..., 1] - n1[..., 1] * normals[..., 0]
    good = np.all(np.abs(det) >= 1e-6, axis=1)
    det = np.where(np.abs(det) < 1e-6, 1.0, det)
    x = (c1 * normals[..., 1] - offsets * n1[..., 1]) / det
    y = (n1[..., 0] * offsets - normals[..., 0] * c1) / det
    return np.stack([x, y], axis=-1), good


def _undistort(points: np.ndarray, camera_matrix: np.ndarray, dist: np.ndarray) -> np.ndarray:
    flat = points.reshape(-1, 1, 2).astype(np.float64)
    return cv2.undistortPoints(flat, camera_matrix, dist, P=camera_matrix).reshape(points.shape)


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


def _by_area(prof: np.ndarray, half: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, ...]:
    """Area method: (offset, contrast, ok) per (T,4,M,K) profile."""
    dark = prof[..., :_N_LEVEL].mean(axis=-1)
    light = prof[..., -_N_LEVEL:].mean(axis=-1)
    contrast = light - dark
    norm = (prof - dark[..., None]) / np.maximum(contrast, 1e-9)[..., None]
    area = (norm.sum(axis=-1) - 0.5 * (norm[..., 0] + norm[..., -1])) * step  # trapezoid
    return half - area, contrast, np.ones(contrast.shape, dtype=bool)


def _by_crossing(
    prof: np.ndarray, half: np.ndarray, step: np.ndarray, cell: np.ndarray, beyond: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Half-level crossing: (offset, contrast, ok) per (T,4,M,K) profile.

    The dark and light levels are the extremes of the profile, at the centres of the
    one-cell border and quiet zone; on a small tag the blur of the edges one cell
    further out (a white data bit inside, darker ground outside) leaks into them, by
    eps = Phi(-cell / (2 sigma)) of each neighbour's step. Their mean is then off by
    eps/2 * ((bit - dark) - (light - ground)); the correction removes it, with sigma from
    the profile's slope at the crossing and the bit and ground levels from `beyond`
    ((T,4,M,2) samples 1.5 cells inside and outside the edge). That first-order model
    removes about half of the bias; _TAIL_GAIN = 2 was fitted on renders of 14-28 px
    tags on grey (128) and white (230) ground, where it brings the range bias from
    +-0.08 px of apparent size to under 0.02 px.
    """
    n_half = _N_OFFSETS // 2
    lo_level = prof[..., :n_half].min(axis=-1)
    hi_level = prof[..., -n_half:].max(axis=-1)
    level = 0.5 * (lo_level + hi_level)
    above = prof >= level[..., None]
    # Slope over a few samples around the crossing (one step alone is mostly noise).
    first = np.argmax(above, axis=-1)[..., None]
    lo_k = np.clip(first - 1 - _SLOPE_HALF_STEPS, 0, _N_OFFSETS - 1)
    hi_k = np.clip(first + _SLOPE_HALF_STEPS, 0, _N_OFFSETS - 1)
    rise = np.take_along_axis(prof, hi_k, axis=-1) - np.take_along_axis(prof, lo_k, axis=-1)
    slope = rise[..., 0] / (np.maximum(hi_k - lo_k, 1)[..., 0] * step)
    sigma = (hi_level - lo_level) / (np.maximum(slope, 1e-6) * math.sqrt(2.0 * math.pi))
    eps = ndtr(-cell / (2.0 * np.maximum(sigma, 0.1)))
    bit, ground = beyond[..., 0], beyond[..., 1]
    level -= _TAIL_GAIN * 0.5 * eps * ((bit - lo_level) - (hi_level - ground))
    above = prof >= level[..., None]
    first = np.argmax(above, axis=-1)  # first sample at or above the level
    clean = np.all(above | (np.arange(_N_OFFSETS) < first[..., None]), axis=-1)  # one step
    k = np.clip(first, 1, _N_OFFSETS - 1)[..., None]
    lo = np.take_along_axis(prof, k - 1, axis=-1)[..., 0]
    hi = np.take_along_axis(prof, k, axis=-1)[..., 0]
    frac = np.where(hi > lo, (level - lo) / np.maximum(hi - lo, 1e-9), 0.5)
    offset = -half + (k[..., 0] - 1 + frac) * step
    return offset, hi_level - lo_level, clean & (first > 0)


def _edge_offsets(
    prof: np.ndarray,
    half_px: np.ndarray,
    cell_px: np.ndarray,
    beyond: np.ndarray,
    allow_area: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Edge position along each (T,4,M,K) profile (dark -> light).

    Returns (T,4,M) offsets from the window centre in pixels and a usable mask. Area
    method where the window reaches the plateaus (cells >= _AREA_MIN_CELL_PX) and is
    already centred near the edge (`allow_area`: not on the first pass, whose window
    may reach past the one-cell plateaus), else the half-level crossing (a small tag's
    window is all transition, but its extremes still bracket the half level).
    """
    step = (2.0 * half_px / (_N_OFFSETS - 1))[:, None, None]
    half = half_px[:, None, None]
    cell = cell_px[:, None, None]
    use_area = allow_area & (cell_px >= _AREA_MIN_CELL_PX)
    if use_area.all():
        offset, contrast, ok = _by_area(prof, half, step)
    elif not use_area.any():
        offset, contrast, ok = _by_crossing(prof, half, step, cell, beyond)
    else:
        pick = use_area[:, None, None]
        area, crossing = _by_area(prof, half, step), _by_crossing(prof, half, step, cell, beyond)
        offset, contrast, ok = (np.where(pick, a, c) for a, c in zip(area, crossing, strict=True))
    return offset, ok & (contrast >= _MIN_CONTRAST) & (np.abs(offset) < half)


def _refine_pass(
    gray: np.ndarray,
    corners: np.ndarray,
    camera_matrix: np.ndarray,
    dist: np.ndarray | None,
    half_cells: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One pass over (T,4,2) image corners -> ((T,4,2) ideal-frame corners, (T,) ok)."""
    sides = corners[:, _NEXT] - corners  # side i runs from corner i to i+1
    lengths = np.linalg.norm(sides, axis=2)
    cell_px = lengths.mean(axis=1) / _BLACK_SQUARE_CELLS
    shape_ok = (cell_px >= _MIN_CELL_PX) & (lengths.min(axis=1) >= 0.5 * lengths.max(axis=1))
    half_px = np.minimum(half_cells * cell_px, _MAX_HALF_PX)  # (T,)
    offsets = np.linspace(-1.0, 1.0, _N_OFFSETS)[None, :] * half_px[:, None]  # (T,K)
    ts = np.linspace(_T_RANGE[0], _T_RANGE[1], _N_ALONG)

    # 1. Sample every profile of every side of every tag in one remap: (T,4,M,K).
    dirs = sides / np.maximum(lengths, 1e-9)[..., None]
    normals = np.stack([dirs[..., 1], -dirs[..., 0]], axis=-1)
    mids = corners + 0.5 * sides - corners.mean(axis=1)[:, None, :]
    outward = np.einsum("tsk,tsk->ts", normals, mids)
    normals = np.where((outward < 0.0)[..., None], -normals, normals)
    base = corners[:, :, None, :] + ts[None, None, :, None] * sides[:, :, None, :]  # (T,4,M,2)
    pts = base[:, :, :, None, :] + offsets[:, None, None, :, None] * normals[:, :, None, None, :]
    rows = pts.reshape(-1, _N_OFFSETS, 2).astype(np.float32)
    prof = cv2.remap(
        gray,
        np.ascontiguousarray(rows[..., 0]),
        np.ascontiguousarray(rows[..., 1]),
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).astype(np.float64)
    prof = prof.reshape(pts.shape[:4])
    # Levels one cell further out on each side: the data bit inside the border cell, the
    # ground outside the quiet zone (their blur tails tilt the crossing of small tags).
    reach = (_NEIGHBOUR_CELLS * cell_px)[:, None, None, None, None] * np.array([-1.0, 1.0])[
        None, None, None, :, None
    ]
    far = (base[:, :, :, None, :] + reach * normals[:, :, None, None, :]).astype(np.float32)
    far_rows = far.reshape(-1, 2, 2)
    beyond = cv2.remap(
        gray,
        np.ascontiguousarray(far_rows[..., 0]),
        np.ascontiguousarray(far_rows[..., 1]),
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    ).astype(np.float64)
    beyond = beyond.reshape(*pts.shape[:3], 2)

    # 2. Edge point on each profile.
    s_edge, ok = _edge_offsets(prof, half_px, cell_px, beyond, allow_area=half_cells <= _HALF_CELLS)
    edge_pts = base + s_edge[..., None] * normals[:, :, None, :]

    # 3. Undistort, fit a line per side, intersect neighbours.
    start = corners
    if dist is not None:
        edge_pts = _undistort(edge_pts, camera_matrix, dist)
        start = _undistort(corners, camera_matrix, dist)
    line_normals, line_offsets, fit_ok = _fit_lines(edge_pts, ok)
    refined, cross_ok = _intersections(line_normals, line_offsets)
    moved = np.linalg.norm(refined - start, axis=2).max(axis=1)
    good = shape_ok & fit_ok & cross_ok & np.all(np.isfinite(refined), axis=(1, 2))
    good &= moved <= cell_px  # a corner that jumps by more than a cell has lost its edges
    return refined, good


def refine_corners_batch(
    gray: np.ndarray,
    corners_px: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """(T,4,2) aruco corners -> ((T,4,2) refined corners in the ideal frame, (T,) ok).

    gray: (H,W) uint8; corners in aruco's order (marker top-left, top-right,
    bottom-right, bottom-left); dist_coeffs None for an undistorted camera. Rows of tags
    that could not be refined are NaN with ok False.
    """
    corners = np.asarray(corners_px, dtype=np.float64).reshape(-1, 4, 2)
    n = corners.shape[0]
    refined = np.full((n, 4, 2), np.nan)
    if n == 0:
        return refined, np.zeros(0, dtype=bool)
    current = corners
    settled = np.zeros(n, dtype=bool)
    failed = np.zeros(n, dtype=bool)
    for k in range(_MAX_PASSES):
        half_cells = _FIRST_HALF_CELLS if k == 0 else _HALF_CELLS
        ideal, good = _refine_pass(gray, current, camera_matrix, dist_coeffs, half_cells)
        active = ~settled & ~failed
        failed |= active & ~good
        update = active & good
        with np.errstate(invalid="ignore"):
            change = np.abs(ideal - refined).max(axis=(1, 2))
        settled |= update & (change < _CONVERGED_PX)
        refined[update] = ideal[update]
        if not np.any(~settled & ~failed):
            break
        if dist_coeffs is not None:
            ideal = _distort_batch(ideal, camera_matrix, dist_coeffs)
        current = np.where(update[:, None, None], ideal, current)
    ok = settled | (~failed & (change < _SETTLED_PX))
    refined[~ok] = np.nan
    return refined, ok


def _distort_batch(ideal: np.ndarray, camera_matrix: np.ndarray, dist: np.ndarray) -> np.ndarray:
    return distort_pixels(ideal.reshape(-1, 2), camera_matrix, dist).reshape(ideal.shape)


def refine_corners(
    gray: np.ndarray,
    corners_px: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray | None,
) -> np.ndarray | None:
    """One tag's (4,2) corners -> (4,2) refined corners in the ideal frame, or None."""
    refined, ok = refine_corners_batch(gray, corners_px, camera_matrix, dist_coeffs)
    return refined[0] if ok[0] else None
