"""Builders for Foxglove well-known messages as JSON dicts (schemas in foxglove_schemas).

Conventions: droneswarm's world frame is NED at the GeoOrigin, so the 3D panel shows it
with z down; LocationFix covariance is converted from NED to the ENU that Foxglove
expects. Ellipsoids are drawn at 2 sigma along the covariance's principal axes.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from droneswarm.rotations import euler_to_quat_wxyz, matrix_to_quat_wxyz

Json = dict[str, Any]

LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "fatal": 5}
_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_IDENTITY_Q: Json = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
ELLIPSOID_SIGMAS = 2.0


def stamp(time_us: int) -> Json:
    t = max(int(time_us), 0)
    return {"sec": t // 1_000_000, "nsec": (t % 1_000_000) * 1000}


def vec3(v: Sequence[float] | np.ndarray) -> Json:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q_wxyz: Sequence[float] | np.ndarray) -> Json:
    w, x, y, z = (float(v) for v in q_wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def yaw_quat(yaw_rad: float) -> Json:
    """Rotation about the frame's z axis (down, in NED) by yaw_rad."""
    return _quat(euler_to_quat_wxyz(0.0, 0.0, float(yaw_rad)))


def matrix_quat(r: np.ndarray) -> Json:
    """Unit quaternion of a (3, 3) rotation matrix (droneswarm.rotations, Shepperd's method)."""
    return _quat(matrix_to_quat_wxyz(r))


def location_fix(
    time_us: int, frame_id: str, lat_deg: float, lon_deg: float, alt_m: float,
    cov_ned_m2: np.ndarray | None,
) -> Json:
    if cov_ned_m2 is None:
        cov, cov_type = [0.0] * 9, 0
    else:
        c = np.asarray(cov_ned_m2, dtype=float)
        cov = (_NED_TO_ENU @ c @ _NED_TO_ENU.T).reshape(9).tolist()
        cov_type = 3
    return {"timestamp": stamp(time_us), "frame_id": frame_id, "latitude": float(lat_deg),
            "longitude": float(lon_deg), "altitude": float(alt_m),
            "position_covariance": cov, "position_covariance_type": cov_type}


def pose_in_frame(time_us: int, frame_id: str, position_m: np.ndarray, yaw_rad: float) -> Json:
    return {"timestamp": stamp(time_us), "frame_id": frame_id,
            "pose": {"position": vec3(position_m), "orientation": yaw_quat(yaw_rad)}}


def frame_transform(time_us: int, parent: str, child: str, parent_from_child: np.ndarray) -> Json:
    t = np.asarray(parent_from_child, dtype=float)
    return {"timestamp": stamp(time_us), "parent_frame_id": parent, "child_frame_id": child,
            "translation": vec3(t[:3, 3]), "rotation": matrix_quat(t[:3, :3])}


def log(time_us: int, level: str | int, name: str, message: str) -> Json:
    lvl = level if isinstance(level, int) else LOG_LEVELS.get(level.lower(), 0)
    return {"timestamp": stamp(time_us), "level": int(lvl), "message": message, "name": name,
            "file": "", "line": 0}


def color(r: float, g: float, b: float, a: float = 1.0) -> Json:
    return {"r": r, "g": g, "b": b, "a": a}


def entity(time_us: int, frame_id: str, entity_id: str, **primitives: list[Json]) -> Json:
    e: Json = {"timestamp": stamp(time_us), "frame_id": frame_id, "id": entity_id,
               "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
                 "models"):
        e[kind] = primitives.get(kind, [])
    return e


def scene_update(time_us: int, entities: Iterable[Json], replace_all: bool = True) -> Json:
    """A SceneUpdate; replace_all first deletes every entity the topic showed before."""
    deletions = [{"timestamp": stamp(time_us), "type": 1, "id": ""}] if replace_all else []
    return {"deletions": deletions, "entities": list(entities)}


def ellipsoid(position_m: np.ndarray, cov_m2: np.ndarray, rgba: Json) -> Json:
    """A sphere primitive stretched to the 2-sigma ellipsoid of cov_m2 (3, 3)."""
    c = np.asarray(cov_m2, dtype=float)
    c = 0.5 * (c + c.T)
    if not np.isfinite(c).all():
        c = np.eye(3)
    vals, vecs = np.linalg.eigh(c)
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] = -vecs[:, 0]
    size = 2.0 * ELLIPSOID_SIGMAS * np.sqrt(np.clip(vals, 1e-8, None))
    return {"pose": {"position": vec3(position_m), "orientation": matrix_quat(vecs)},
            "size": vec3(size), "color": rgba}


def text(position_m: np.ndarray, label: str, rgba: Json, font_size: float = 14.0) -> Json:
    return {"pose": {"position": vec3(position_m), "orientation": dict(_IDENTITY_Q)},
            "billboard": True, "font_size": font_size, "scale_invariant": True,
            "color": rgba, "text": label}


def line_list(points_m: Sequence[np.ndarray], rgba: Json, thickness: float = 0.05) -> Json:
    """Segments 0-1, 2-3, ... (points in pairs)."""
    return {"type": 2, "pose": {"position": vec3((0.0, 0.0, 0.0)),
                                "orientation": dict(_IDENTITY_Q)},
            "thickness": thickness, "scale_invariant": False,
            "points": [vec3(p) for p in points_m], "color": rgba, "colors": [], "indices": []}
