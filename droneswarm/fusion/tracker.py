"""TargetTracker: a constant-velocity information filter fed by exactly-once observations.

State (6,): position (3,) and velocity (3,) in world NED metres (m, m/s). Observations
are position contributions (d = 3) identified by (source, seq). They are filtered in
canonical order (time_us, source, seq), each gated by a chi-squared test of its
innovation against the prediction, so the track is a function of the set of observations
whatever the arrival order. The filter keeps its walk up to the newest observation it
has processed and extends it when observations arrive after that tail (the common case:
cost per observation flat over the flight). One older than the tail (counted in
late_observations and refilters) makes it filter again from the last step before it
that the new observation cannot have changed: an accepted step whose walk so far read
only observations before it (a start test reads its whole window and the next one). With
many drones one link is often a little behind another, so a late sighting is usually
seconds old and this re-walks seconds, not the flight. All give the same bits.
Process noise: white acceleration of std tracker_accel_std_mps2.

Robust start: the track starts at the first observation that has, within
tracker_init_window_us after it, tracker_init_count - 1 others consistent with it (their
difference within the chi-squared bound, allowing tracker_initial_velocity_std_mps of
motion), from at least two sources when more than one source observes the target within
that window. A lone outlier therefore never seeds the track, and one source cannot start
it against another that sees the target at the same time, while a target that drones see
one at a time (passes minutes apart, as in the default scenario) still gets a track.
After tracker_reinit_after consecutive rejections the track starts again, the same way,
from the first rejected observation of the streak: a track that lost the target finds it
again. The same id with two contents is an equivocation: both versions are excluded.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from itertools import compress
from operator import not_

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.contribution import Contribution, ContributionId, canonicalize, check_header
from droneswarm.fusion.errors import FusionError, InvalidContributionError
from droneswarm.fusion.gating import chi2_bound
from droneswarm.fusion.results import AddResult

_H_DIM = 3
_DIAG3 = np.arange(3)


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


def _src_key(s: int | str) -> tuple[int, int, str]:
    return (0, s, "") if isinstance(s, int) else (1, 0, s)


def _not_a_contribution(c: object) -> InvalidContributionError:
    return InvalidContributionError("contribution", f"is a {type(c).__name__}, not a "
                                    "Contribution")


class TargetTracker:
    """One target's constant-velocity track from position observations (d = 3)."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config if config is not None else FusionConfig()
        self._obs: list[_Obs] = []
        self._orders: list[tuple[int, tuple[int, int, str], int]] = []  # _obs[i].order
        self._ids: list[ContributionId] = []  # _obs[i].id
        self._by_id: dict[ContributionId, _Obs] = {}
        # The filter walk so far: the state after each of _obs[:_done] (None: no track),
        # whether it was accepted, the loop's state after the last step, and the indices
        # of the start tests the walk made whose window may still take new observations.
        self._states: list[_State | None] = []
        self._accepted: list[bool] = []
        # _reach[i]: the highest index the walk had read when it finished step i (an upper
        # bound); with _accepted[i], the walk may resume at i + 1 after an insertion above it
        self._reach: list[int] = []
        self._done = 0
        self._tail: tuple[_State | None, int, int] | None = None
        self._tail_reach = -1
        self._starts: list[int] = []
        self._stale = False  # a removal: filter everything again
        self._late_from: int | None = None  # lowest index of an observation added late
        self.late_observations = 0  # observations that came before the processed tail
        self.refilters = 0  # re-filters from before the tail (late observations, removals)
        self.steps_walked = 0  # filter steps taken (a re-filter's cost, for tests / benches)
        self._equivocated: dict[ContributionId, set[bytes]] = {}
        self.duplicates = 0
        self.invalid = 0

    def __len__(self) -> int:
        return len(self._obs)

    def add(self, c: Contribution, now_us: int | None = None) -> AddResult:
        """Add one position observation (mean (3,), cov (3, 3) in m, m^2)."""
        if not isinstance(c, Contribution):
            self.invalid += 1
            return AddResult("invalid", (None, None), _not_a_contribution(c))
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
        cid = (c.source, int(c.seq))
        seen = self._equivocated.get(cid)
        if seen is not None:
            if content in seen:
                self.duplicates += 1
                return AddResult("duplicate", cid)
            seen.add(content)
            return AddResult("equivocation", cid)
        old = self._by_id.get(cid)
        if old is not None:
            if content == old.content:
                self.duplicates += 1
                return AddResult("duplicate", cid)
            self._remove(old)  # two contents for one id: neither is used
            self._equivocated[cid] = {old.content, content}
            return AddResult("equivocation", cid)
        obs = _Obs((int(c.time_us), _src_key(c.source), int(c.seq)), cid, int(c.time_us),
                   symops.unpack(yp)[0], yv.copy(), content)
        pos = bisect.bisect_left(self._orders, obs.order)
        self._obs.insert(pos, obs)
        self._orders.insert(pos, obs.order)
        self._ids.insert(pos, cid)
        self._by_id[cid] = obs
        if pos < self._done:
            self.late_observations += 1
            self._late_from = pos if self._late_from is None else min(self._late_from, pos)
        return AddResult("accepted", cid)

    @property
    def equivocated_ids(self) -> tuple[ContributionId, ...]:
        return tuple(sorted(self._equivocated, key=lambda i: (_src_key(i[0]), i[1])))

    def _remove(self, obs: _Obs) -> None:
        pos = self._obs.index(obs)
        del self._obs[pos]
        del self._orders[pos]
        del self._ids[pos]
        del self._by_id[obs.id]
        self._stale = True

    # ------------------------------------------------------------------ filtering
    def _q(self, dt_s: float) -> np.ndarray:
        """(6, 6) white-acceleration process noise over dt_s: q [[dt^3/3 I, dt^2/2 I],
        [dt^2/2 I, dt I]]. Filled in place rather than with np.block, which was a quarter
        of a re-filter's time; the same bits for dt_s >= +0.0 (the zeros are +0.0 either
        way), so a negative one, -0.0 included, takes the np.block path."""
        q = self.config.tracker_accel_std_mps2 ** 2
        if not (dt_s >= 0.0 and math.copysign(1.0, dt_s) > 0.0):
            i3 = np.eye(3)
            return q * np.block([[dt_s ** 3 / 3 * i3, dt_s ** 2 / 2 * i3],
                                 [dt_s ** 2 / 2 * i3, dt_s * i3]])
        out = np.zeros((6, 6))
        out[_DIAG3, _DIAG3] = dt_s ** 3 / 3
        out[_DIAG3, _DIAG3 + 3] = dt_s ** 2 / 2
        out[_DIAG3 + 3, _DIAG3] = dt_s ** 2 / 2
        out[_DIAG3 + 3, _DIAG3 + 3] = dt_s
        return q * out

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

    def _window_end(self, i: int) -> int:
        """One past the last observation in observation i's start window (its time plus
        tracker_init_window_us, inclusive, in canonical order)."""
        return bisect.bisect_right(self._orders, (self._obs[i].time_us
                                                  + self.config.tracker_init_window_us,
                                                  (3, 0, ""), 0))

    def _consistent_start(self, i: int, end: int) -> bool:
        """Whether observation i can start the track: the observations within the window
        after it that a constant-velocity line through them fits (residuals inside the
        chi-squared bound, with white-acceleration slack) include i and number at least
        tracker_init_count, from two sources when more than one source observes the
        target within the window. end: _window_end(i), which the walk also needs."""
        cfg = self.config
        obs = self._obs
        a = obs[i]
        bound = chi2_bound(cfg.gate_confidence, _H_DIM)
        group = obs[i:end]
        if len(group) < cfg.tracker_init_count:
            return False
        dt = np.array([(o.time_us - a.time_us) * 1e-6 for o in group])
        z = np.array([np.linalg.solve(o.y_mat, o.y_vec) for o in group])
        slack = (cfg.tracker_accel_std_mps2 * dt ** 2 / 2.0) ** 2
        w = [np.linalg.inv(np.linalg.inv(o.y_mat) + np.eye(3) * q)
             for o, q in zip(group, slack.tolist(), strict=True)]
        keep = np.ones(len(group), dtype=bool)
        for _round in range(2):  # fit, drop what does not fit, fit again
            if int(keep.sum()) < cfg.tracker_init_count:
                return False  # (nothing fits: the fit would have no position to solve)
            n_mat = np.zeros((6, 6))
            n_mat[3:, 3:] = np.eye(3) / cfg.tracker_initial_velocity_std_mps ** 2
            rhs = np.zeros(6)
            for k in np.flatnonzero(keep).tolist():
                h = np.hstack([np.eye(3), dt[k] * np.eye(3)])
                n_mat += h.T @ w[k] @ h
                rhs += h.T @ w[k] @ z[k]
            sol = np.linalg.solve(n_mat, rhs)
            res = z - (sol[:3] + dt[:, None] * sol[3:])
            d2 = np.array([float(r @ wk @ r) for r, wk in zip(res, w, strict=True)])
            keep = d2 <= bound
        if not keep[0] or int(keep.sum()) < cfg.tracker_init_count:
            return False
        sources = {group[k].id[0] for k in np.flatnonzero(keep).tolist()}
        return len(sources) >= 2 or len({o.id[0] for o in group}) == 1

    def _start(self, ob: _Obs) -> _State:
        v0 = self.config.tracker_initial_velocity_std_mps
        y_mat = np.zeros((6, 6))
        y_mat[:3, :3] = ob.y_mat
        y_mat[3:, 3:] = np.eye(3) / v0 ** 2
        y_vec = np.zeros(6)
        y_vec[:3] = ob.y_vec
        return _State(ob.time_us, y_mat, y_vec)

    def _run(self) -> None:
        """Bring the filter up to date with the set: extend it from where it stopped when
        every new observation comes after the processed tail in canonical order, else
        filter the whole set again (counted in `refilters`). Both give the same bits: the
        loop is one deterministic walk, and it resumes at the first of its steps that
        reads a new observation (the step at the old tail, or an earlier pending start
        test whose window reaches the new observations)."""
        obs = self._obs
        if self._done == len(obs) and not self._stale:
            return
        late, self._late_from = self._late_from, None
        full = self._stale or self._done == 0
        if full or late is not None:
            if self._done > 0:
                self.refilters += 1
            i = 0 if full or late is None else self._resume_point(late)
            del self._states[i:], self._accepted[i:], self._reach[i:]
            self._starts = [j for j in self._starts if j < i]
            if i == 0:
                self._tail, self._tail_reach = None, -1
            else:  # the walk as it stood after accepting step i - 1
                self._tail, self._tail_reach = (self._states[i - 1], 0, 0), self._reach[i - 1]
            self._done = i
        else:
            t_new = obs[self._done].time_us
            window = self.config.tracker_init_window_us
            starts = self._starts
            k = 0
            while k < len(starts) and obs[starts[k]].time_us + window < t_new:
                k += 1
            if k < len(starts):  # a start test that the new observations could change
                i = starts[k]
                del self._states[i:], self._accepted[i:], self._reach[i:], starts[k:]
                self._tail = None  # (its reach stays the old tail's: an upper bound)
            else:
                i = self._done
            del starts[:k]  # older start tests can no longer be changed by appends
        self._stale = False
        self._walk(i)

    def _resume_point(self, late: int) -> int:
        """The step to filter again from after observations were inserted at index late
        and above: one after the last accepted step before late whose walk had read only
        observations below late (then nothing it did can change, and the loop's state there
        is that step's: the track, no streak of rejections), else 0."""
        accepted, reach = self._accepted, self._reach
        i = min(late, len(accepted))
        while i > 0 and not (accepted[i - 1] and reach[i - 1] < late):
            i -= 1
        return i

    def _walk(self, i: int) -> None:
        """The filter loop from step i on (states and accepted hold the steps before)."""
        bound = chi2_bound(self.config.gate_confidence, _H_DIM)
        obs = self._obs
        states, accepted, reach_at = self._states, self._accepted, self._reach
        grow = len(obs) - len(states)
        states.extend([None] * grow)
        accepted.extend([False] * grow)
        reach_at.extend([len(obs)] * grow)
        if self._tail is not None:
            track, streak, streak_start = self._tail
        else:
            track, streak, streak_start = None, 0, 0
        reach = self._tail_reach
        while i < len(obs):
            ob = obs[i]
            self.steps_walked += 1
            if track is None:
                self._starts.append(i)
                # the test reads its window and, by where the window ends, the next one
                end = self._window_end(i)
                reach = max(reach, end)
                if self._consistent_start(i, end):
                    track = self._start(ob)
                    accepted[i], streak = True, 0
                states[i] = track
                reach_at[i] = reach
                i += 1
                continue
            reach = max(reach, i)
            y_mat, y_vec = self._predict(track.y_mat, track.y_vec,
                                         (ob.time_us - track.time_us) * 1e-6)
            p = np.linalg.inv(y_mat)
            x = p @ y_vec
            r = np.linalg.inv(ob.y_mat)
            innov = r @ ob.y_vec - x[:3]
            d2 = float(innov @ np.linalg.solve(p[:3, :3] + r, innov))
            if d2 <= bound:
                y_mat = y_mat.copy()
                y_vec = y_vec.copy()
                y_mat[:3, :3] += ob.y_mat
                y_vec[:3] += ob.y_vec
                track = _State(ob.time_us, y_mat, y_vec)
                accepted[i], streak = True, 0
                states[i] = track
                reach_at[i] = reach
                i += 1
                continue
            streak += 1
            if streak == 1:
                streak_start = i
            states[i] = track
            if streak >= self.config.tracker_reinit_after:
                # Lost: start again from the first rejection of the streak.
                for j in range(streak_start, i + 1):
                    states[j] = None
                track, streak, i = None, 0, streak_start
                continue
            i += 1
        self._tail = (track, streak, streak_start)
        self._tail_reach = reach
        self._done = len(obs)

    def estimate(self, time_us: int) -> TrackEstimate:
        """The track at time_us from every observation up to time_us, predicted forward."""
        self._run()
        pos = bisect.bisect_right(self._orders, (time_us, (2, 0, ""), 0))
        if pos == 0:
            raise FusionError(f"no observation at or before time_us={time_us}")
        back = pos - 1
        states = self._states
        while back >= 0 and states[back] is None:
            back -= 1
        if back < 0:
            raise FusionError(f"no track at time_us={time_us}: no observation before it "
                              f"started one (see tracker_init_count)")
        st = states[back]
        assert st is not None
        y_mat, y_vec = self._predict(st.y_mat, st.y_vec, (time_us - st.time_us) * 1e-6)
        cov = np.linalg.inv(y_mat)
        cov = (cov + cov.T) / 2.0
        mean = cov @ y_vec
        ids = self._ids[:pos] if pos < len(self._ids) else self._ids
        flags = self._accepted[:pos] if pos < len(self._accepted) else self._accepted
        acc = tuple(compress(ids, flags))
        rej = tuple(compress(ids, map(not_, flags)))
        return TrackEstimate(int(time_us), mean, cov, len(acc), len(rej), acc, rej)
