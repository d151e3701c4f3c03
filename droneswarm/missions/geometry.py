"""Plane and space geometry the planners and validation share (numpy only).

Polygons are (N, 2) arrays of (north, east) metres, closed implicitly (last vertex joins
the first), in either winding; no repeated closing vertex.
"""

from __future__ import annotations

import numpy as np

from droneswarm.missions.errors import PlanningError


def as_polygon(value: object, name: str = "polygon") -> np.ndarray:
    """A finite (N, 2) float polygon with N >= 3 and non-zero area, or PlanningError."""
    p = np.array(value, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3 or not np.all(np.isfinite(p)):
        raise PlanningError(f"{name} must be a finite (N>=3, 2) array of NED metres, got {p.shape}")
    if len(p) > 3 and np.allclose(p[0], p[-1]):
        p = p[:-1]
    if abs(polygon_area(p)) < 1e-9:
        raise PlanningError(f"{name} has zero area")
    return p


def polygon_area(p: np.ndarray) -> float:
    """Signed area in m^2 (shoelace); the sign depends on the winding."""
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def is_convex(p: np.ndarray) -> bool:
    d1 = np.roll(p, -1, axis=0) - p
    d2 = np.roll(d1, -1, axis=0)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    cross = cross[np.abs(cross) > 1e-9 * max(1.0, float(np.max(np.abs(p))) ** 2)]
    return bool(np.all(cross > 0) or np.all(cross < 0))


def contains(p: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(M,) bool: which of the (M, 2) points lie inside polygon p (even-odd rule)."""
    pts = np.atleast_2d(pts)
    x, y = pts[:, 0:1], pts[:, 1:2]
    a, b = p, np.roll(p, -1, axis=0)
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    straddle = (ay > y) != (by > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ax + (y - ay) * (bx - ax) / (by - ay)
    hits = straddle & (x < x_cross)
    return np.asarray(np.count_nonzero(hits, axis=1) % 2 == 1)


def nearest_boundary_point(p: np.ndarray, pt: np.ndarray) -> np.ndarray:
    """(2,) the point of the polygon's edges nearest to the (2,) point."""
    a, b = p, np.roll(p, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", pt - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.asarray(closest[int(np.argmin(np.linalg.norm(closest - pt, axis=1)))])


def distance_to_boundary(p: np.ndarray, pt: np.ndarray) -> float:
    """Distance in metres from the (2,) point to the polygon's nearest edge."""
    return float(np.linalg.norm(nearest_boundary_point(p, pt) - pt))


def segment_crosses_polygon(p: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> bool:
    """True when the 2-D segment s0-s1 properly crosses an edge of polygon p."""
    a, b = p, np.roll(p, -1, axis=0)

    def orient(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.asarray(
            (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1])
            - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])
        )

    d1, d2 = orient(a, b, s0), orient(a, b, s1)
    d3, d4 = orient(s0, s1, a), orient(s0, s1, b)
    return bool(np.any((d1 * d2 < 0) & (d3 * d4 < 0)))


def clip_halfplane(p: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Part of polygon p where dot(x, normal) <= offset (Sutherland-Hodgman), (K, 2)."""
    out: list[np.ndarray] = []
    n = len(p)
    for i in range(n):
        cur, nxt = p[i], p[(i + 1) % n]
        dc, dn = float(cur @ normal) - offset, float(nxt @ normal) - offset
        if dc <= 0:
            out.append(cur)
        if dc * dn < 0:
            out.append(cur + (nxt - cur) * (dc / (dc - dn)))
    return np.array(out, dtype=float).reshape(-1, 2)


def clip_band(p: np.ndarray, axis: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Part of polygon p with lo <= dot(x, axis) <= hi, (K, 2) (K may be 0)."""
    q = clip_halfplane(p, axis, hi)
    return clip_halfplane(q, -axis, -lo) if len(q) else q


def segment_distances(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """(n, m) least distances in metres between segments p0[i]-p1[i] (n, 3) and
    q0[j]-q1[j] (m, 3), vectorised Ericson closest-point method."""
    d1, d2 = p1 - p0, q1 - q0
    r = p0[:, None, :] - q0[None, :, :]
    a = np.einsum("ij,ij->i", d1, d1)[:, None]
    e = np.einsum("ij,ij->i", d2, d2)[None, :]
    b = d1 @ d2.T
    c = np.einsum("ik,ijk->ij", d1, r)
    f = np.einsum("jk,ijk->ij", d2, r)
    eps = 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = a * e - b * b
        s = np.where(denom > eps, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = np.where(e > eps, (b * s + f) / e, 0.0)
        s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), s)
        s = np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s)
        t = np.clip(t, 0.0, 1.0)
        # Degenerate segments (points).
        s = np.where(a <= eps, 0.0, s)
        t = np.where(a <= eps, np.where(e > eps, np.clip(f / e, 0.0, 1.0), 0.0), t)
        s = np.where((e <= eps) & (a > eps), np.clip(-c / a, 0.0, 1.0), s)
        s = np.nan_to_num(s)
        t = np.nan_to_num(t)
    gap = r + s[..., None] * d1[:, None, :] - t[..., None] * d2[None, :, :]
    return np.asarray(np.linalg.norm(gap, axis=2))


def segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Least distance in metres between 3-D segments p0-p1 and q0-q1."""
    args = (np.atleast_2d(np.asarray(v, dtype=float)) for v in (p0, p1, q0, q1))
    return float(segment_distances(*args)[0, 0])
