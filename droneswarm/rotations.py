"""Rotations, the one copy: quaternions (w, x, y, z) <-> matrices, ZYX Euler angles, yaw,
rotation about z, angle wrapping, and the angle of a rotation matrix.

A base module (numpy and math only) that every layer and sitl import, so the conventions
live in one place: quaternions are Hamilton, scalar first, and rotate vectors from the
body frame into the local frame (MAVLink's ATTITUDE_QUATERNION q: body FRD -> local NED);
Euler angles are ZYX, R = Rz(yaw) Ry(pitch) Rx(roll) (MAVLink ATTITUDE, g2o/TORO
VERTEX3); yaw is the rotation about the local z (down) axis, positive north -> east.
The scalar helpers work on plain floats (the simulator calls them per vehicle at 50 Hz).
Callers that need input checks (finite, unit norm) do them before calling.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def wrap_pi(angle_rad: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (float(angle_rad) + math.pi) % (2.0 * math.pi) - math.pi


def rot_z(yaw_rad: float) -> np.ndarray:
    """(3, 3) rotation about z by yaw_rad (maps the rotated frame into the base)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """(3, 3) R = Rz(yaw) Ry(pitch) Rx(roll) (body FRD -> NED for MAVLink's angles)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def euler_to_quat_wxyz(roll_rad: float, pitch_rad: float,
                       yaw_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the same rotation as euler_to_matrix, as plain floats."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_wxyz_to_matrix(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion (4,) (w, x, y, z), normalised here."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat_wxyz(r: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z), w >= 0, of a (3, 3) rotation matrix.

    Shepperd's method: pivots on the largest of w, x, y, z, accurate for every rotation
    including 180 degrees.
    """
    m = np.asarray(r, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    k = int(np.argmax((trace, m[0, 0], m[1, 1], m[2, 2])))
    if k == 0:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif k == 1:
        s = 2.0 * math.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0))
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif k == 2:
        s = 2.0 * math.sqrt(max(1.0 + m[1, 1] - m[0, 0] - m[2, 2], 0.0))
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 + m[2, 2] - m[0, 0] - m[1, 1], 0.0))
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    quat = np.asarray(q)
    quat /= np.linalg.norm(quat)
    return np.negative(quat) if quat[0] < 0.0 else quat


def quat_yaw_rad(q_wxyz: Sequence[float] | np.ndarray) -> float:
    """Yaw (ZYX) of a quaternion (4,) (w, x, y, z)."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def matrix_yaw_rad(r: np.ndarray) -> float:
    """Yaw (ZYX) of a (3, 3) rotation matrix, or of the rotation block of a (4, 4) pose."""
    return math.atan2(float(r[1, 0]), float(r[0, 0]))


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotation matrices (..., 3, 3), in [0, pi]."""
    c = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))
