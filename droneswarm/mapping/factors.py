"""GTSAM keys, noise models and factors of the merged graph.

Key scheme: keyframe k of drone d is X((d << 32) | k) and tag t is L(t)
(gtsam.symbol_shorthand). Pose covariances are in GTSAM tangent order (module submap).
The landmark factor is the tag's position in the keyframe's body frame,
h(X, L) = X^-1 L, with analytic Jacobians [skew(h), -I] and R^T.
"""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from droneswarm.mapping.geometry import to_pose2, to_pose3

Factor = gtsam.NonlinearFactor


def pose_key(drone_id: int, kf: int) -> int:
    """GTSAM key of keyframe kf of drone drone_id."""
    return int(X((int(drone_id) << 32) | int(kf)))


def tag_key(tag_id: int) -> int:
    """GTSAM key of tag tag_id."""
    return int(L(int(tag_id)))


def gaussian(cov: np.ndarray) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, dtype=float))


def robust(model: gtsam.noiseModel.Base, kernel: str, dcs_phi: float) -> gtsam.noiseModel.Base:
    """Wrap model in a robust kernel ("none" returns it unchanged)."""
    if kernel == "dcs":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.DCS.Create(dcs_phi),
                                              model)
    return model


def between(k1: int, k2: int, rel: np.ndarray, model: gtsam.noiseModel.Base,
            dim: int) -> Factor:
    if dim == 2:
        return gtsam.BetweenFactorPose2(k1, k2, to_pose2(rel), model)
    return gtsam.BetweenFactorPose3(k1, k2, to_pose3(rel), model)


def prior(k: int, pose: np.ndarray, sigma_m: float, sigma_rad: float, dim: int) -> Factor:
    if dim == 2:
        model = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_m, sigma_m, sigma_rad]))
        return gtsam.PriorFactorPose2(k, to_pose2(pose), model)
    model = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_rad] * 3 + [sigma_m] * 3))
    return gtsam.PriorFactorPose3(k, to_pose3(pose), model)


def gravity(k: int, sigma_rad: float) -> Factor:
    """Body z axis points down in NED (roll and pitch observed by the autopilot)."""
    down = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
    model = gtsam.noiseModel.Isotropic.Sigma(2, sigma_rad)
    return gtsam.AttitudeFactorPose3(k, down, model, down)


def _landmark_error(measured_m: np.ndarray, kx: int, kl: int) -> Callable[..., np.ndarray]:
    """h(X, L) - measured, h = X^-1 L and its Jacobians [skew(h), -I], R^T computed by
    gtsam.Pose3.transformTo in C++ (one call per linearization instead of a dozen numpy
    ones: the callbacks were most of an LM iteration)."""
    def error(this: gtsam.CustomFactor, values: gtsam.Values,
              jacobians: list[np.ndarray] | None) -> np.ndarray:
        pose = values.atPose3(kx)
        if jacobians is None:
            return pose.transformTo(values.atPoint3(kl)) - measured_m
        h_pose = np.zeros((3, 6), order="F")
        h_point = np.zeros((3, 3), order="F")
        h = pose.transformTo(values.atPoint3(kl), h_pose, h_point)
        jacobians[0] = h_pose
        jacobians[1] = h_point
        return h - measured_m

    return error


def landmark(kx: int, kl: int, measured_m: np.ndarray, model: gtsam.noiseModel.Base) -> Factor:
    """Tag kl seen from keyframe kx at measured_m (3,) in the keyframe's body frame."""
    return gtsam.CustomFactor(model, [kx, kl],
                              _landmark_error(np.asarray(measured_m, float), kx, kl))
