"""The tracker extends its filter as observations arrive and gives the bits of a full
re-filter of the same set, whatever the arrival order and wherever queries fall."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.fusion import Contribution, FusionConfig, FusionError, TargetTracker

R = np.diag([0.25, 0.25, 0.5])


def flight(seed: int, n: int, n_sources: int, gap_every: int, outlier_rate: float,
           jump_at: int) -> list[Contribution]:
    """A moving target seen by n_sources drones at irregular times, with gaps longer than
    the start window, 30 m outliers and a 40 m jump (a restart) at jump_at."""
    rng = np.random.default_rng(seed)
    p0, v0 = np.array([5.0, 2.0, -15.0]), np.array([1.5, -0.5, 0.0])
    out, t_us = [], 0
    for i in range(n):
        t_us += int(rng.integers(50_000, 2_000_000))
        if gap_every and i % gap_every == gap_every - 1:
            t_us += 15_000_000
        z = p0 + v0 * t_us * 1e-6 + rng.multivariate_normal(np.zeros(3), R)
        if i >= jump_at:
            z = z + [40.0, 0.0, 0.0]
        if rng.random() < outlier_rate:
            z = z + rng.normal(0.0, 30.0, 3)
        src = int(rng.integers(1, n_sources + 1))
        out.append(Contribution.from_mean_cov(src, i, t_us, "target", z, R))
    return out


def snapshot(trk: TargetTracker, times_us: list[int]) -> list[tuple[object, ...]]:
    """Every estimate's bits and ids at times_us (or the error it raised)."""
    rows: list[tuple[object, ...]] = []
    for t in times_us:
        try:
            e = trk.estimate(t)
        except FusionError as err:
            rows.append(("error", str(err)))
            continue
        rows.append((e.mean.tobytes(), e.cov.tobytes(), e.accepted_ids, e.rejected_ids))
    return rows


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 60), n_sources=st.integers(1, 3),
       gap_every=st.sampled_from([0, 7, 20]), outlier_rate=st.sampled_from([0.0, 0.1, 0.3]),
       jump_at=st.integers(0, 80), late_rate=st.sampled_from([0.0, 0.05, 0.5]),
       query_rate=st.sampled_from([0.1, 0.5, 1.0]), order_seed=st.integers(0, 10_000))
def test_incremental_equals_a_full_refilter_for_any_arrival_order(
        seed: int, n: int, n_sources: int, gap_every: int, outlier_rate: float,
        jump_at: int, late_rate: float, query_rate: float, order_seed: int) -> None:
    obs = flight(seed, n, n_sources, gap_every, outlier_rate, jump_at)
    rng = np.random.default_rng(order_seed)
    # mostly time order, with some observations held back and delivered late
    order = sorted(range(n), key=lambda i: i + (rng.integers(1, 30) if rng.random() < late_rate
                                                else 0))
    times = sorted({o.time_us for o in obs} | {obs[-1].time_us + 3_000_000})
    live = TargetTracker()
    for k, i in enumerate(order):
        assert live.add(obs[i]).ok
        if rng.random() < query_rate:  # a query in between extends the filter
            got = snapshot(live, times)
            batch = TargetTracker()
            for j in order[:k + 1]:
                batch.add(obs[j])
            assert got == snapshot(batch, times)
    batch = TargetTracker()
    for i in range(n):
        batch.add(obs[i])
    assert snapshot(live, times) == snapshot(batch, times)
    assert live.refilters <= live.late_observations


def test_time_ordered_arrival_never_refilters_from_scratch() -> None:
    """One source, observations in time order with a query after each: the walk only
    extends, so the cost per observation does not grow with the flight."""
    obs = flight(3, 300, 1, 0, 0.05, 10_000)
    trk = TargetTracker()
    started = 0
    for o in obs:
        trk.add(o)
        try:
            trk.estimate(o.time_us)
            started += 1
        except FusionError:  # no track before the second consistent sighting
            assert started == 0
    assert started >= 299
    assert trk.refilters == 0 and trk.late_observations == 0
    assert trk.estimate(obs[-1].time_us).n_accepted >= 270


def test_a_late_observation_is_counted_and_changes_the_track() -> None:
    """An observation older than the processed tail re-filters the whole set (counted),
    and the result is the batch one, not the stale extension."""
    obs = flight(4, 40, 2, 0, 0.0, 10_000)
    trk = TargetTracker()
    for o in obs[:20] + obs[21:]:
        trk.add(o)
    before = trk.estimate(obs[-1].time_us)
    trk.add(obs[20])
    after = trk.estimate(obs[-1].time_us)
    assert trk.late_observations == 1 and trk.refilters >= 1
    assert obs[20].id in after.accepted_ids and after.n_accepted == before.n_accepted + 1
    batch = TargetTracker()
    for o in obs:
        batch.add(o)
    assert batch.estimate(obs[-1].time_us).mean.tobytes() == after.mean.tobytes()


def test_a_pending_start_is_decided_again_when_its_window_fills() -> None:
    """No track from one sighting; a second consistent sighting inside the start window
    (delivered after a query) starts it at the first one, exactly as a batch would."""
    cfg = FusionConfig()
    a = Contribution.from_mean_cov(1, 0, 1_000_000, "target", [0.0, 0.0, -10.0], R)
    b = Contribution.from_mean_cov(2, 0, 4_000_000, "target", [3.0, 0.0, -10.0], R)
    trk = TargetTracker(cfg)
    trk.add(a)
    try:
        trk.estimate(a.time_us)
        raise AssertionError("one sighting started a track")
    except FusionError:
        pass
    trk.add(b)
    est = trk.estimate(b.time_us)
    assert est.accepted_ids == (a.id, b.id)
    batch = TargetTracker(cfg)
    batch.add(b)
    batch.add(a)
    assert batch.estimate(b.time_us).mean.tobytes() == est.mean.tobytes()
    assert trk.estimate(a.time_us).accepted_ids == (a.id,)
