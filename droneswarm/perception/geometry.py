"""Frame changes for detections: quaternions, yaw, body -> local with covariance, and
interpolation of the drone's pose at a detection time. Pure numpy, no MAVLink.

Conventions: quaternions are Hamilton, scalar first (w, x, y, z), and rotate vectors from
the body frame into the local frame (MAVLink ATTITUDE_QUATERNION's q: body FRD -> local
NED). Yaw is the rotation about the local z (down) axis, positive from north to east.

Covariance of body_to_local (p_local = p_drone + R p_body, R = R(q) local_from_body):
    cov = R diag(pos_std^2) R^T            sensor noise, rotated into the local frame
        + drone_cov                        uncertainty of the drone's position
        + J yaw_var J^T                    uncertainty of the drone's heading
with J = dR/dyaw p_body. A yaw error d_yaw rotates the whole attitude about local z,
R -> Rz(d_yaw) R, so dR/dyaw = [e_z]x R and J = e_z x (R p_body) = (-(Rp)_y, (Rp)_x, 0):
a heading error moves the tag sideways in proportion to its horizontal offset, never
vertically. Roll and pitch errors are taken as already inside pos_std (they are small
for a stabilised camera) and the three terms are assumed independent.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from droneswarm import rotations
from droneswarm.perception._checks import finite_float, float_array, rotation_matrix
from droneswarm.perception.errors import PerceptionError

_QUAT_NORM_TOL = 1e-2  # |q| must be 1 within this (then it is renormalised)
_COV_SYM_TOL = 1e-9
_E_Z = np.array([0.0, 0.0, 1.0])


def _unit_quat(name: str, q: Any) -> np.ndarray:
    quat = float_array(name, q, (4,))
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > _QUAT_NORM_TOL:
        raise PerceptionError(f"{name}: not a unit quaternion (|q| = {norm:.6g})")
    return quat / norm


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z) -> (3,3) rotation matrix (checked, then
    droneswarm.rotations)."""
    return rotations.quat_wxyz_to_matrix(_unit_quat("q", q))


def matrix_to_quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    """(3,3) rotation matrix -> (4,) unit quaternion (w, x, y, z) with w >= 0 (checked,
    then droneswarm.rotations' Shepperd method, accurate for every rotation)."""
    return rotations.matrix_to_quat_wxyz(rotation_matrix("rotation", rotation))


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    """(3,3) rotation about z by `yaw_rad` (NED: north towards east)."""
    return rotations.rot_z(finite_float("yaw_rad", yaw_rad))


def wrap_angle_rad(angle_rad: float) -> float:
    """`angle_rad` wrapped into [-pi, pi)."""
    return rotations.wrap_pi(angle_rad)


def yaw_jacobian(rotation_local_from_body: np.ndarray, position_body_m: np.ndarray) -> np.ndarray:
    """(3,) d(R p_body)/d(yaw) = e_z x (R p_body) (see the module docstring)."""
    return np.cross(_E_Z, rotation_local_from_body @ position_body_m)


def _covariance(name: str, value: Any) -> np.ndarray:
    cov = float_array(name, value, (3, 3))
    if not np.allclose(cov, cov.T, atol=_COV_SYM_TOL, rtol=1e-9):
        raise PerceptionError(f"{name}: not symmetric")
    cov = 0.5 * (cov + cov.T)
    if float(np.linalg.eigvalsh(cov)[0]) < -1e-12 * max(1.0, float(np.abs(cov).max())):
        raise PerceptionError(f"{name}: not positive semi-definite")
    return cov


def body_to_local(
    position_body_m: np.ndarray,
    pos_std_m: np.ndarray,
    q_local_from_body_wxyz: np.ndarray,
    drone_position_local_m: np.ndarray,
    drone_cov_m2: np.ndarray,
    yaw_std_rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """A body-frame detection -> ((3,) position_local_m, (3,3) cov_m2) in the local frame.

    position_body_m (3,), pos_std_m (3,) (per body axis, >= 0), q_local_from_body_wxyz (4,),
    drone_position_local_m (3,), drone_cov_m2 (3,3) symmetric PSD, yaw_std_rad >= 0.
    The covariance is the sum of the three terms in the module docstring; it is
    symmetric, and positive definite whenever pos_std_m is positive.
    """
    p_body = float_array("position_body_m", position_body_m, (3,))
    std = float_array("pos_std_m", pos_std_m, (3,))
    if np.any(std < 0.0):
        raise PerceptionError(f"pos_std_m: must be >= 0, got {std}")
    rot = quat_wxyz_to_matrix(_unit_quat("q_local_from_body_wxyz", q_local_from_body_wxyz))
    p_drone = float_array("drone_position_local_m", drone_position_local_m, (3,))
    drone_cov = _covariance("drone_cov_m2", drone_cov_m2)
    yaw_std = finite_float("yaw_std_rad", yaw_std_rad, min_value=0.0)

    position_local = p_drone + rot @ p_body
    jac = yaw_jacobian(rot, p_body)
    cov = (rot * std**2) @ rot.T + drone_cov + (yaw_std**2) * np.outer(jac, jac)
    return position_local, 0.5 * (cov + cov.T)


def _bracket(times_us: Any, t_us: Any, n_name: str, n: int) -> tuple[int, float]:
    """Index i and fraction a with t = times[i] + a (times[i+1] - times[i])."""
    times = float_array("times_us", times_us, (None,))
    if times.shape[0] != n:
        raise PerceptionError(f"times_us: {times.shape[0]} samples but {n_name} has {n}")
    if n == 0:
        raise PerceptionError("times_us: no samples")
    if np.any(np.diff(times) <= 0.0):
        raise PerceptionError("times_us: must be strictly increasing")
    t = finite_float("t_us", t_us)
    if t < times[0] or t > times[-1]:
        raise PerceptionError(
            f"t_us: {t:.0f} is outside the sampled range [{times[0]:.0f}, {times[-1]:.0f}]"
        )
    if n == 1:
        return 0, 0.0
    i = int(np.searchsorted(times, t, side="right")) - 1
    i = min(max(i, 0), n - 2)
    return i, (t - times[i]) / (times[i + 1] - times[i])


def interpolate_position(times_us: np.ndarray, positions_m: np.ndarray, t_us: float) -> np.ndarray:
    """(3,) linear interpolation of (N,3) positions_m sampled at (N,) times_us, at t_us.

    times_us must be strictly increasing; t_us outside [times_us[0], times_us[-1]] raises
    PerceptionError (no extrapolation). N = 1 works only at exactly that time.
    """
    pos = float_array("positions_m", positions_m, (None, 3))
    i, a = _bracket(times_us, t_us, "positions_m", pos.shape[0])
    if pos.shape[0] == 1:
        return pos[0].copy()
    return (1.0 - a) * pos[i] + a * pos[i + 1]


def interpolate_yaw(times_us: np.ndarray, yaws_rad: np.ndarray, t_us: float) -> float:
    """Yaw at t_us from (N,) yaws_rad at (N,) times_us, along the shorter arc; in [-pi, pi).

    Between two samples the yaw turns by their difference wrapped into [-pi, pi), so
    interpolating 179 deg -> -179 deg passes through 180 deg, not 0.
    """
    yaws = float_array("yaws_rad", yaws_rad, (None,))
    i, a = _bracket(times_us, t_us, "yaws_rad", yaws.shape[0])
    if yaws.shape[0] == 1:
        return wrap_angle_rad(yaws[0])
    step = wrap_angle_rad(yaws[i + 1] - yaws[i])
    return wrap_angle_rad(yaws[i] + a * step)
