"""PCM-style pairwise consistency of inter-robot constraints and a maximum consistent set.

Two constraints between the same pair of frames (r, s) are pairwise consistent when they
agree on the transform r_from_s up to what their covariances and the local maps' drift
allow. Every gate is k sigma (`pcm_k_sigma`) of a variance built from the data, never an
absolute distance:
- each constraint's own variance (trace of its translation / rotation covariance block);
- drift between the two constraints along each local map: rho_t * d (m^2) and rho_r * d
  (rad^2) for a separation d in metres, rho being the drone's odometry variance per metre
  travelled (droneswarm.mapping.drift), and the lateral effect of a rotation error,
  var_rot * d^2 (with a third of the drift's, as for a random walk);
- `pcm_gate_m` / `pcm_gate_rad` only as small floors (numerical noise of exact data).
Each constraint is a correspondence (p in s's frame -> q in r's frame), oriented when it
is a relative-pose closure (it then carries its own full hypothesis H = r_from_s),
unoriented for a shared tag (rigid motions preserve distances, and heights when the
frames are gravity-aligned).

The maximum clique of the consistency graph (Mangelson et al., PCM, ICRA 2018) is
approximated greedily in degree order from a few seeds, deterministically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droneswarm.mapping.config import MappingConfig

_CHUNK = 256


@dataclass(frozen=True)
class PairNoise:
    """Per-constraint variances (n,) and the two frames' drift rates for one pair.

    var_t_m2, var_r_rad2: each constraint's translation / rotation variance (trace);
    rho_*_r, rho_*_s: drift variance per metre of frame r (q side) and s (p side).
    """

    var_t_m2: np.ndarray
    var_r_rad2: np.ndarray
    rho_t_r: float = 0.0
    rho_t_s: float = 0.0
    rho_r_r: float = 0.0
    rho_r_s: float = 0.0

    def take(self, idx: np.ndarray) -> PairNoise:
        return PairNoise(self.var_t_m2[idx], self.var_r_rad2[idx], self.rho_t_r, self.rho_t_s,
                         self.rho_r_r, self.rho_r_s)

    def scaled(self, f: float) -> PairNoise:
        """Every variance and drift rate times f (a variance factor)."""
        return PairNoise(self.var_t_m2 * f, self.var_r_rad2 * f, self.rho_t_r * f,
                         self.rho_t_s * f, self.rho_r_r * f, self.rho_r_s * f)


def _dist(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...k,...k->...", a, a))


def drift_variances(var_t_m2: np.ndarray, var_r_rad2: np.ndarray,
                    rho: tuple[np.ndarray | float, np.ndarray | float, np.ndarray | float,
                               np.ndarray | float],
                    lp: np.ndarray, lq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation and rotation variances of a difference whose constraints' own
    variances sum to var_t_m2 / var_r_rad2, over lp (s side) and lq (r side) metres of
    separation: each frame's drift over its side's distance, rho (rho_t_r, rho_t_s,
    rho_r_r, rho_r_s per metre), and the rotation variance's lever arm. Elementwise (any
    broadcastable shapes); the one rule of the PCM test (gate_variances), the agreement
    of rows with a fitted transform (alignment.agreeing_rows) and its batched form
    (agreement.agreeing)."""
    rho_t_r, rho_t_s, rho_r_r, rho_r_s = rho
    var_r = var_r_rad2 + rho_r_r * lq + rho_r_s * lp
    sep = np.maximum(lp, lq)
    var_t = (var_t_m2 + rho_t_r * lq + rho_t_s * lp + var_r_rad2 * sep**2
             + (rho_r_r * lq + rho_r_s * lp) * sep**2 / 3.0)
    return var_t, var_r


def gate_variances(noise: PairNoise, rows: np.ndarray, cols: np.ndarray | slice,
                   lp: np.ndarray, lq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation and rotation variances (len(rows), n) of the difference of two
    constraints separated by lp (s side) and lq (r side) metres."""
    return drift_variances(noise.var_t_m2[rows, None] + noise.var_t_m2[None, cols],
                           noise.var_r_rad2[rows, None] + noise.var_r_rad2[None, cols],
                           (noise.rho_t_r, noise.rho_t_s, noise.rho_r_r, noise.rho_r_s),
                           lp, lq)


def consistency_rows(rows: np.ndarray, p_m: np.ndarray, q_m: np.ndarray, h: np.ndarray,
                     oriented: np.ndarray, noise: PairNoise,
                     config: MappingConfig, cols: np.ndarray | None = None) -> np.ndarray:
    """(len(rows), n) bool: is row i (an index into the n constraints) consistent with j;
    with cols, (len(rows), len(cols)) against those columns only (the same test)."""
    c: np.ndarray | slice = slice(None) if cols is None else cols
    r = h[:, :3, :3]
    t = h[:, :3, 3]
    p_c, q_c, o_c, r_c, t_c = p_m[c], q_m[c], oriented[c], r[c], t[c]
    dp = p_m[rows, None, :] - p_c[None, :, :]  # (c, n, 3)
    dq = q_m[rows, None, :] - q_c[None, :, :]
    lp, lq = _dist(dp), _dist(dq)
    var_t, var_r = gate_variances(noise, rows, c, lp, lq)
    k = config.pcm_k_sigma
    gate = np.maximum(k * np.sqrt(var_t), config.pcm_gate_m)
    ok = np.abs(lp - lq) < gate
    if config.gravity_aligned:
        ok &= np.abs(dp[..., 2] - dq[..., 2]) < gate
    o_rows = oriented[rows]
    if np.any(o_rows):  # oriented row i predicts every q_j from p_j
        pred = np.swapaxes(r[rows] @ p_c.T, 1, 2) + t[rows, None, :]  # (c, n, 3)
        ok &= ~o_rows[:, None] | (_dist(pred - q_c[None, :, :]) < gate)
    if np.any(o_c):  # oriented column j predicts q_i from p_i
        pred_c = np.swapaxes(r_c @ p_m[rows].T, 1, 2) + t_c[:, None, :]  # (n, c, 3)
        ok &= ~o_c[None, :] | (_dist(pred_c - q_m[None, rows, :]).T < gate)
    both = o_rows[:, None] & o_c[None, :]
    if np.any(both):  # angle of R_i^T R_j from its trace = <R_i, R_j> (Frobenius)
        tr = r[rows].reshape(-1, 9) @ r_c.reshape(-1, 9).T
        ang = np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
        gate_rad = np.maximum(k * np.sqrt(var_r), config.pcm_gate_rad)
        ok &= ~both | (ang < gate_rad)
    return ok


def consistency_matrix(p_m: np.ndarray, q_m: np.ndarray, h: np.ndarray, oriented: np.ndarray,
                       noise: PairNoise, config: MappingConfig) -> np.ndarray:
    """(n, n) bool pairwise consistency. p_m, q_m (n, 3); h (n, 4, 4); oriented (n,) bool."""
    n = len(p_m)
    adj = np.zeros((n, n), dtype=bool)
    for i0 in range(0, n, _CHUNK):
        rows = np.arange(i0, min(n, i0 + _CHUNK))
        adj[rows] = consistency_rows(rows, p_m, q_m, h, oriented, noise, config)
    adj &= adj.T
    np.fill_diagonal(adj, True)
    return adj


def consistency_of(m: int, p_m: np.ndarray, q_m: np.ndarray, h: np.ndarray,
                   oriented: np.ndarray, noise: PairNoise, config: MappingConfig) -> np.ndarray:
    """(m, n) bool: the first m rows of consistency_matrix(...) (symmetric test, diagonal
    True), at O(m n) instead of O(n^2): what a few candidates need against many accepted
    constraints (w10000: 2,300 of them per drone pair, 46 s of a 111 s merge as a full
    matrix)."""
    n = len(p_m)
    head = np.arange(m)
    out = np.zeros((m, n), dtype=bool)
    for i0 in range(0, m, _CHUNK):
        rows = head[i0:i0 + _CHUNK]
        out[rows] = consistency_rows(rows, p_m, q_m, h, oriented, noise, config)
    back = np.zeros((n, m), dtype=bool)  # each row j against the first m columns
    back[:m] = out[:, :m]  # the first m rows are computed above
    for j0 in range(m, n, _CHUNK):
        rows = np.arange(j0, min(n, j0 + _CHUNK))
        back[rows] = consistency_rows(rows, p_m, q_m, h, oriented, noise, config, cols=head)
    out &= back.T
    out[head, head] = True
    return out


def prefilter(p_m: np.ndarray, q_m: np.ndarray, h: np.ndarray, oriented: np.ndarray,
              noise: PairNoise, config: MappingConfig, max_n: int = 600,
              n_hypotheses: int = 256) -> np.ndarray:
    """At most max_n indices worth a full PCM, when there are more than max_n constraints.

    Each of n_hypotheses oriented constraints (a fixed-seed sample, so replicas agree) is a
    hypothesis of r_from_s; the constraints consistent with the hypotheses scoring at least
    half the best one survive, most-voted first. O(n_hypotheses * n) instead of O(n^2); the
    consensus only has to seed the alignment, verification grows the accepted set.
    """
    n = len(p_m)
    if n <= max_n or not np.any(oriented):
        return np.arange(n)
    cand = np.random.default_rng(0).permutation(np.flatnonzero(oriented))[:n_hypotheses]
    blocks: list[np.ndarray] = []
    tried = 0
    while tried < len(cand):  # RANSAC stopping rule: P(no inlier hypothesis) < 1e-4
        blocks.append(consistency_rows(cand[tried:tried + 32], p_m, q_m, h, oriented, noise,
                                       config))
        tried += len(blocks[-1])
        w = max(int(b.sum(axis=1).max()) for b in blocks) / n
        if 0 < w < 1 and tried >= np.log(1e-4) / np.log(1.0 - w):
            break
    rows = np.vstack(blocks)
    count = rows.sum(axis=1)
    good = count >= max(2, count.max() // 2)
    votes = rows[good].sum(axis=0)
    keep = np.flatnonzero(votes > 0)
    if len(keep) > max_n:  # the best-supported ones; verification grows the rest later
        keep = np.sort(keep[np.argsort(-votes[keep], kind="stable")[:max_n]])
    return keep


def max_clique(adj: np.ndarray, n_seeds: int = 8) -> np.ndarray:
    """Indices (sorted) of a large clique of adj (n, n) bool: greedy in degree order."""
    n = len(adj)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    degree = adj.sum(axis=1)
    order = np.argsort(-degree, kind="stable")
    best: list[int] = []
    for seed in order[:n_seeds]:
        if degree[seed] <= len(best):
            break
        clique = [int(seed)]
        mask = adj[seed].copy()
        for v in order:
            if v != seed and mask[v]:
                clique.append(int(v))
                mask &= adj[v]
        if len(clique) > len(best):
            best = clique
    return np.array(sorted(best), dtype=np.int64)
