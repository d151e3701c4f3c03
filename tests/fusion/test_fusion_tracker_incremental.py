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


@settings(max_examples=100, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 70), n_sources=st.integers(1, 3),
       gap_every=st.sampled_from([0, 5, 11]), outlier_rate=st.sampled_from([0.1, 0.3, 0.6]),
       jump_at=st.integers(0, 80), reinit=st.integers(1, 4),
       window_s=st.sampled_from([1, 3, 10]), late=st.lists(st.integers(0, 69), max_size=8),
       hold=st.integers(1, 40))
def test_a_re_filter_from_the_last_safe_step_equals_a_full_one(
        seed: int, n: int, n_sources: int, gap_every: int, outlier_rate: float,
        jump_at: int, reinit: int, window_s: int, late: list[int], hold: int) -> None:
    """Late sightings resume the walk from the last accepted step before them whose walk
    read nothing at or above them. Short re-start streaks and windows make re-starts and
    pending start tests common, so a resume point that is one step too high, a start
    test's window end read one short, or a stale tail would show here: the live tracker,
    queried after every sighting, against a fresh one fed the same set."""
    cfg = FusionConfig(tracker_reinit_after=reinit, tracker_init_window_us=window_s * 1_000_000)
    obs = flight(seed, n, n_sources, gap_every, outlier_rate, jump_at)
    held = sorted({i for i in late if i < n})
    order = [i for i in range(n) if i not in held]
    for k, i in enumerate(held):  # each held one arrives `hold` sightings after its time
        order.insert(min(len(order), i + hold + k), i)
    times = sorted({o.time_us for o in obs} | {obs[-1].time_us + 3_000_000})
    live = TargetTracker(cfg)
    for k, i in enumerate(order):
        assert live.add(obs[i]).ok
        if k % 2:  # queries extend the walk in between
            snapshot(live, times[-1:])
        if i in held or k == len(order) - 1:  # where a resume happens, and the end
            batch = TargetTracker(cfg)
            for j in sorted(order[:k + 1]):
                batch.add(obs[j])
            assert snapshot(live, times) == snapshot(batch, times)


def test_a_late_sighting_re_walks_from_just_before_it_not_the_flight() -> None:
    """300 sightings in time order, then one from a second drone's slower link, a few
    sightings old: the walk resumes just before it (a handful of steps), not from the
    start (300), and gives the full re-filter's bits."""
    obs = flight(3, 300, 1, 0, 0.0, 10_000)
    trk = TargetTracker()
    for o in obs[:2]:
        trk.add(o)
    for o in obs[2:]:
        trk.add(o)
        trk.estimate(o.time_us)
    walked = trk.steps_walked
    t_late = (obs[-4].time_us + obs[-3].time_us) // 2
    z = np.array([5.0, 2.0, -15.0]) + np.array([1.5, -0.5, 0.0]) * t_late * 1e-6
    late = Contribution.from_mean_cov(9, 0, t_late, "target", z, R)
    trk.add(late)
    got = trk.estimate(obs[-1].time_us)
    assert trk.late_observations == 1 and trk.refilters == 1
    assert trk.steps_walked - walked <= 5, trk.steps_walked - walked
    assert late.id in got.accepted_ids
    batch = TargetTracker()
    for o in [*obs, late]:
        batch.add(o)
    want = batch.estimate(obs[-1].time_us)
    assert (got.mean.tobytes(), got.cov.tobytes(), got.accepted_ids) == (
        want.mean.tobytes(), want.cov.tobytes(), want.accepted_ids)


def test_a_late_sighting_inside_a_start_window_decides_that_start_again() -> None:
    """Drone 1 starts the track from two sightings (0 s, 1 s); drone 2's sighting at 5 s,
    far from them, arrives after drone 1's sightings at 12 s and on. It lands just past
    the start test's window end in canonical order (the next index, which the test read to
    know where its window ends), yet inside the window in time: with two drones in the
    window and only drone 1's sightings consistent, that start no longer holds. Resuming
    after the start would keep it; the walk must re-decide it."""
    def at(src: int, seq: int, t_s: float, x_m: float) -> Contribution:
        return Contribution.from_mean_cov(src, seq, int(t_s * 1e6), "target",
                                          [x_m, 0.0, -10.0], R)
    early = [at(1, 0, 0.0, 0.0), at(1, 1, 1.0, 1.0)]
    later = [at(1, 2 + k, 12.0 + k, 12.0 + k) for k in range(6)]
    odd = at(2, 0, 5.0, 80.0)
    trk = TargetTracker()
    for o in early + later:
        trk.add(o)
        if o is not early[0]:
            trk.estimate(o.time_us)
    assert early[0].id in trk.estimate(later[-1].time_us).accepted_ids
    trk.add(odd)
    got = trk.estimate(later[-1].time_us)
    batch = TargetTracker()
    for o in [odd, *later, *early]:
        batch.add(o)
    want = batch.estimate(later[-1].time_us)
    assert early[0].id not in want.accepted_ids  # the two-drone rule undid that start
    assert (got.mean.tobytes(), got.accepted_ids, got.rejected_ids) == (
        want.mean.tobytes(), want.accepted_ids, want.rejected_ids)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(dt_s=st.one_of(st.floats(0.0, 1e4), st.floats(-10.0, 0.0), st.just(0.0),
                      st.floats(1e-300, 1e-290)),
       accel=st.floats(1e-3, 50.0))
def test_process_noise_has_the_bits_of_the_block_formula(dt_s: float, accel: float) -> None:
    """The filled-in-place Q is byte for byte the np.block one the tracker used, so the
    track (and every recorded world version holding it) keeps its bits."""
    trk = TargetTracker(FusionConfig(tracker_accel_std_mps2=accel))
    i3 = np.eye(3)
    want = accel ** 2 * np.block([[dt_s ** 3 / 3 * i3, dt_s ** 2 / 2 * i3],
                                  [dt_s ** 2 / 2 * i3, dt_s * i3]])
    assert trk._q(dt_s).tobytes() == want.tobytes()
