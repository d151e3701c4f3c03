"""Rigid-transform helpers: 4x4 homogeneous poses, gtsam conversion, closed-form alignment.

Rotations themselves (quaternions, yaw, angles) are droneswarm.rotations'.
Poses are (4, 4) homogeneous matrices everywhere in droneswarm.mapping; planar (2D)
data are the same matrices with z = 0 and rotation about z only. `umeyama` is the
closed-form least-squares rigid alignment (Umeyama 1991 / Horn 1987, no scale), the one
copy in droneswarm (`umeyama_rt` gives R (3, 3), t (3,) for (N, 3) -> (N, 3) point sets);
its `yaw_only` variant solves the 4-DOF case of gravity-aligned frames and planar data.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from droneswarm.rotations import matrix_yaw_rad, rot_z


def yaw_pose(position_m: np.ndarray, yaw_rad: float) -> np.ndarray:
    """(4, 4) pose with rotation about z by yaw_rad and translation position_m (3,)."""
    t = np.eye(4)
    t[:3, :3] = rot_z(yaw_rad)
    t[:3, 3] = position_m
    return t


def planar_pose(x_m: float, y_m: float, theta_rad: float) -> np.ndarray:
    """(4, 4) pose of a Pose2 (x, y, theta)."""
    return yaw_pose(np.array([x_m, y_m, 0.0]), theta_rad)


def inverse(t: np.ndarray) -> np.ndarray:
    """Inverse of a (..., 4, 4) rigid transform."""
    r = np.swapaxes(t[..., :3, :3], -1, -2)
    out = np.zeros_like(t)
    out[..., :3, :3] = r
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", r, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def to_gtsam(t: np.ndarray, dim: int) -> gtsam.Pose2 | gtsam.Pose3:
    """(4, 4) pose -> gtsam.Pose2 (dim 2) or gtsam.Pose3 (dim 3)."""
    if dim == 2:
        return gtsam.Pose2(float(t[0, 3]), float(t[1, 3]), matrix_yaw_rad(t))
    return gtsam.Pose3(gtsam.Rot3(t[:3, :3]), t[:3, 3].astype(float))


def to_pose2(t: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(t[0, 3]), float(t[1, 3]), matrix_yaw_rad(t))


def to_pose3(t: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3(t[:3, :3]), t[:3, 3].astype(float))


def from_gtsam(p: gtsam.Pose2 | gtsam.Pose3) -> np.ndarray:
    """gtsam.Pose2 / Pose3 -> (4, 4) pose."""
    if isinstance(p, gtsam.Pose2):
        return planar_pose(p.x(), p.y(), p.theta())
    return np.asarray(p.matrix(), dtype=float)


def umeyama_rt(src_m: np.ndarray, dst_m: np.ndarray, yaw_only: bool = False,
               weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form rigid fit: R (3, 3), t (3,) minimising sum w |R src + t - dst|^2.

    src_m, dst_m: (n, 3) corresponding points; weights (n,) or None. yaw_only restricts the
    rotation to the z axis (gravity-aligned frames, planar data); it needs n >= 2 distinct
    points in xy, the full case n >= 3 non-collinear (degenerate input gives the best of the
    minimum-norm solutions, callers check support). No scale (Umeyama 1991 with c = 1).
    """
    src = np.asarray(src_m, dtype=float).reshape(-1, 3)
    dst = np.asarray(dst_m, dtype=float).reshape(-1, 3)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    a, b = src - mu_s, dst - mu_d
    if yaw_only:
        dot = float(np.sum(w * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
        cross = float(np.sum(w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])))
        r = rot_z(math.atan2(cross, dot))
    else:
        cov = (b * w[:, None]).T @ a
        u, _, vt = np.linalg.svd(cov)
        d = np.eye(3)
        d[2, 2] = np.sign(np.linalg.det(u @ vt)) or 1.0
        r = u @ d @ vt
    return r, mu_d - r @ mu_s


def umeyama(src_m: np.ndarray, dst_m: np.ndarray, yaw_only: bool = False,
            weights: np.ndarray | None = None) -> np.ndarray:
    """The fit of umeyama_rt as one (4, 4) transform T (dst ~ T src)."""
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = umeyama_rt(src_m, dst_m, yaw_only, weights)
    return t


def project_yaw(t: np.ndarray) -> np.ndarray:
    """The yaw-and-shift part of a (4, 4) transform (drops roll and pitch)."""
    return yaw_pose(t[:3, 3], matrix_yaw_rad(t))
