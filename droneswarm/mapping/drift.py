"""How fast a drone's local map drifts, from its own odometry covariances.

rho_t (m^2 per m) and rho_r (rad^2 per m): the translation and rotation variance the
odometry adds per metre travelled (ratio of sums over the drone's odometry edges, so
rotation-only edges do not divide by ~0). A random walk: after d metres of odometry the
position variance is rho_t d + rho_r d^3 / 3 and the heading variance rho_r d. These set
the PCM gates (droneswarm.mapping.consistency) and the drift term of the re-test of a
rejected closure (droneswarm.mapping.problem), instead of absolute metres. Both are
scaled by the residual scale the drone's own loop closures show (closure_scale2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droneswarm.mapping.geometry import inverse
from droneswarm.mapping.store import DroneData
from droneswarm.mapping.submap import EdgeKind, dof_of
from droneswarm.stats import chi2_ppf

MIN_CLOSURES = 10  # intra closures needed to measure a drone's residual scale
CHAIN_LOOPS_PER_KF = 0.15  # below: the map drifts like its odometry chain (kitti, CSAIL)


@dataclass(frozen=True)
class Drift:
    """Drift rates (already multiplied by scale2) and the residual scale of the drone's
    stated covariances: scale2 = median chi2 of its own closures at its refined map /
    the median of chi2(dof), in (1e-4, 1] (1 when it cannot be measured)."""

    rho_t_m2_per_m: float
    rho_r_rad2_per_m: float
    scale2: float = 1.0
    chain_like: bool = True  # fewer than CHAIN_LOOPS_PER_KF own closures per keyframe

    @property
    def stated_rho_t_m2_per_m(self) -> float:
        """The drift rate as the odometry covariances state it (not rescaled)."""
        return self.rho_t_m2_per_m / self.scale2

    @property
    def stated_rho_r_rad2_per_m(self) -> float:
        return self.rho_r_rad2_per_m / self.scale2


def cov_traces(cov: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(translation, rotation) variance traces of covariances (n, dof, dof), GTSAM order."""
    c = np.asarray(cov, dtype=float).reshape(-1, *np.shape(cov)[-2:])
    if dim == 2:
        return c[:, 0, 0] + c[:, 1, 1], c[:, 2, 2]
    return (np.trace(c[:, 3:, 3:], axis1=1, axis2=2), np.trace(c[:, :3, :3], axis1=1, axis2=2))


def drift_of(d: DroneData, scale2: float = 1.0) -> Drift:
    """The drone's drift rates from its odometry edges (zero when it has none or stood),
    times scale2 (see Drift)."""
    sel = (d.e_kind == EdgeKind.ODOMETRY) & d.intra_mask()
    loops = int(np.sum((d.e_kind == EdgeKind.CLOSURE) & d.intra_mask()))
    chain = loops < CHAIN_LOOPS_PER_KF * max(d.n_kf, 1)
    if not np.any(sel):
        return Drift(0.0, 0.0, scale2, chain)
    length = float(np.sum(np.linalg.norm(d.e_rel[sel, :3, 3], axis=1)))
    if not length > 1e-9:
        return Drift(0.0, 0.0, scale2, chain)
    vt, vr = cov_traces(d.e_cov[sel], d.dim)
    return Drift(scale2 * float(np.sum(vt)) / length, scale2 * float(np.sum(vr)) / length,
                 scale2, chain)


def closure_scale2(d: DroneData, local: np.ndarray) -> float | None:
    """Residual scale of drone d's own closures at its refined local poses (n, 4, 4):
    median chi2 / median of chi2(dof), clipped to [1e-4, 1]; None with < MIN_CLOSURES.

    Public pose graphs state covariances 10-1000x looser than their residuals; gates from
    the stated ones would let everything through. Only closures count (odometry alone
    fits itself exactly)."""
    sel = np.flatnonzero((d.e_kind == EdgeKind.CLOSURE) & d.intra_mask())
    if len(sel) < MIN_CLOSURES:
        return None
    chi = edge_chi2(d, local, sel)
    return float(np.clip(np.median(chi) / chi2_ppf(0.5, dof_of(d.dim)), 1e-4, 1.0))


def edge_chi2(d: DroneData, local: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """(m,) chi2 of drone d's edges `sel` (indices into its edges) at its local poses
    local (n, 4, 4). The residual is z^-1 a^-1 b as (rotvec, translation) in 3D and
    (x, y, theta) in 2D, GTSAM's Logmap to first order."""
    dlt = inverse(d.e_rel[sel]) @ inverse(local[d.e_from[sel]]) @ local[d.e_to[sel]]
    r = dlt[:, :3, :3]
    ang = np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                     r[:, 1, 0] - r[:, 0, 1]], axis=1)
    rotvec = axis * np.where(ang > 1e-9, ang / np.maximum(2.0 * np.sin(ang), 1e-12), 0.5)[:, None]
    xi = (np.column_stack([dlt[:, 0, 3], dlt[:, 1, 3], rotvec[:, 2]]) if d.dim == 2
          else np.column_stack([rotvec, dlt[:, :3, 3]]))
    return np.asarray(np.einsum("na,na->n", xi,
                                np.linalg.solve(d.e_cov[sel], xi[:, :, None])[:, :, 0]))
