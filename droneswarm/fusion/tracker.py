"""TargetTracker: a constant-velocity information filter fed by exactly-once observations.

State (6,): position (3,) and velocity (3,) in world NED metres (m, m/s). Observations
are position contributions (d = 3) identified by (source, seq). They are filtered in
canonical order (time_us, source, seq), each gated by a chi-squared test of its
innovation against the prediction, so the track is a function of the set of observations:
a late or out-of-order observation re-filters from the last state before it, which gives
the same bits as filtering the whole set again. Process noise: white acceleration of std
tracker_accel_std_mps2.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.contribution import Contribution, ContributionId, canonicalize, check_header
from droneswarm.fusion.errors import FusionError
from droneswarm.fusion.gating import chi2_bound
from droneswarm.fusion.results import AddResult

_H_DIM = 3


@dataclass(frozen=True)
class TrackEstimate:
    """The track at time_us: mean (6,) = position, velocity; cov (6, 6)."""

    time_us: int
    mean: np.ndarray
    cov: np.ndarray
    n_accepted: int
    n_rejected: int
    accepted_ids: tuple[ContributionId, ...]
    rejected_ids: tuple[ContributionId, ...]

    @property
    def position_m(self) -> np.ndarray:
        return self.mean[:3]

    @property
    def velocity_mps(self) -> np.ndarray:
        return self.mean[3:]


@dataclass(frozen=True)
class _Obs:
    order: tuple[int, tuple[int, int, str], int]  # (time_us, source sort key, seq)
    id: ContributionId
    time_us: int
    y_mat: np.ndarray  # (3, 3) R^-1
    y_vec: np.ndarray  # (3,) R^-1 z
    content: bytes


@dataclass(frozen=True)
class _State:
    time_us: int
    y_mat: np.ndarray  # (6, 6)
    y_vec: np.ndarray  # (6,)
    accepted: bool


def _src_key(s: int | str) -> tuple[int, int, str]:
    return (0, s, "") if isinstance(s, int) else (1, 0, s)


class TargetTracker:
    """One target's constant-velocity track from position observations (d = 3)."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config if config is not None else FusionConfig()
        self._obs: list[_Obs] = []
        self._orders: list[tuple[int, tuple[int, int, str], int]] = []  # _obs[i].order
        self._by_id: dict[ContributionId, _Obs] = {}
        self._states: list[_State] = []  # filtered state after each of _obs[: len]
        self.duplicates = 0
        self.invalid = 0

    def __len__(self) -> int:
        return len(self._obs)

    def add(self, c: Contribution, now_us: int | None = None) -> AddResult:
        """Add one position observation (mean (3,), cov (3, 3) in m, m^2)."""
        err = check_header(c, self.config, now_us, _H_DIM)
        if err is None:
            canon = canonicalize([c], _H_DIM, self.config)
            err = canon.bad[0][1] if canon.bad else None
        if err is not None:
            self.invalid += 1
            return AddResult("invalid", c.id, err)
        yp, yv = canon.yp[:, 0:1], canon.yv[:, 0]
        content = yp.tobytes() + yv.tobytes() + int(c.time_us).to_bytes(8, "little",
                                                                       signed=True)
        obs = _Obs((int(c.time_us), _src_key(c.source), int(c.seq)), c.id, int(c.time_us),
                   symops.unpack(yp)[0], yv.copy(), content)
        old = self._by_id.get(c.id)
        if old is not None:
            self.duplicates += 1
            if content >= old.content:
                return AddResult("duplicate", c.id)
            self._remove(old)  # keep the canonical (smallest) content: order-free
        pos = bisect.bisect_left(self._orders, obs.order)
        self._obs.insert(pos, obs)
        self._orders.insert(pos, obs.order)
        self._by_id[c.id] = obs
        del self._states[pos:]
        return AddResult("accepted", c.id, replaced=old is not None)

    def _remove(self, obs: _Obs) -> None:
        pos = self._obs.index(obs)
        del self._obs[pos]
        del self._orders[pos]
        del self._states[pos:]
        del self._by_id[obs.id]

    # ------------------------------------------------------------------ filtering
    def _q(self, dt_s: float) -> np.ndarray:
        q = self.config.tracker_accel_std_mps2 ** 2
        i3 = np.eye(3)
        return q * np.block([[dt_s ** 3 / 3 * i3, dt_s ** 2 / 2 * i3],
                             [dt_s ** 2 / 2 * i3, dt_s * i3]])

    def _predict(self, y_mat: np.ndarray, y_vec: np.ndarray, dt_s: float,
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Information-form prediction through covariance: F P F^T + Q."""
        if dt_s == 0.0:
            return y_mat, y_vec
        p = np.linalg.inv(y_mat)
        x = p @ y_vec
        f = np.eye(6)
        f[:3, 3:] = dt_s * np.eye(3)
        p2 = f @ p @ f.T + self._q(dt_s)
        y2 = np.linalg.inv((p2 + p2.T) / 2.0)
        y2 = (y2 + y2.T) / 2.0
        return y2, y2 @ (f @ x)

    def _run(self) -> None:
        bound = chi2_bound(self.config.gate_confidence, _H_DIM)
        v0 = self.config.tracker_initial_velocity_std_mps
        for i in range(len(self._states), len(self._obs)):
            ob = self._obs[i]
            if i == 0:
                y_mat = np.zeros((6, 6))
                y_mat[:3, :3] = ob.y_mat
                y_mat[3:, 3:] = np.eye(3) / v0 ** 2
                y_vec = np.zeros(6)
                y_vec[:3] = ob.y_vec
                self._states.append(_State(ob.time_us, y_mat, y_vec, True))
                continue
            prev = self._states[-1]
            y_mat, y_vec = self._predict(prev.y_mat, prev.y_vec,
                                         (ob.time_us - prev.time_us) * 1e-6)
            p = np.linalg.inv(y_mat)
            x = p @ y_vec
            r = np.linalg.inv(ob.y_mat)
            z = r @ ob.y_vec
            innov = z - x[:3]
            d2 = float(innov @ np.linalg.solve(p[:3, :3] + r, innov))
            accepted = d2 <= bound
            if accepted:
                y_mat = y_mat.copy()
                y_vec = y_vec.copy()
                y_mat[:3, :3] += ob.y_mat
                y_vec[:3] += ob.y_vec
            self._states.append(_State(ob.time_us, y_mat, y_vec, accepted))

    def estimate(self, time_us: int) -> TrackEstimate:
        """The track at time_us from every observation up to time_us, predicted forward."""
        self._run()
        pos = bisect.bisect_right(self._orders, (time_us, (2, 0, ""), 0))
        if pos == 0:
            raise FusionError(f"no observation at or before time_us={time_us}")
        st = self._states[pos - 1]
        y_mat, y_vec = self._predict(st.y_mat, st.y_vec, (time_us - st.time_us) * 1e-6)
        cov = np.linalg.inv(y_mat)
        cov = (cov + cov.T) / 2.0
        mean = cov @ y_vec
        acc = tuple(o.id for o, s in zip(self._obs[:pos], self._states[:pos], strict=True)
                    if s.accepted)
        rej = tuple(o.id for o, s in zip(self._obs[:pos], self._states[:pos], strict=True)
                    if not s.accepted)
        return TrackEstimate(int(time_us), mean, cov, len(acc), len(rej), acc, rej)
