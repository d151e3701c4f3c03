"""The constant-velocity target tracker: two algebras one answer, any order one track."""

from __future__ import annotations

import numpy as np
import pytest

from droneswarm.fusion import Contribution, FusionConfig, FusionError, TargetTracker

R = np.diag([0.25, 0.25, 0.5])


def observations(seed: int, n: int = 40) -> tuple[list[Contribution], np.ndarray, np.ndarray]:
    """A target from p0 at velocity v0, observed every 0.1 s by three drones in turn."""
    rng = np.random.default_rng(seed)
    p0, v0 = np.array([10.0, -5.0, -20.0]), np.array([2.0, 1.0, 0.0])
    out = []
    for i in range(n):
        t_us = 100_000 * i
        z = p0 + v0 * t_us * 1e-6 + rng.multivariate_normal(np.zeros(3), R)
        out.append(Contribution.from_mean_cov(i % 3 + 1, i // 3, t_us, "target", z, R))
    return out, p0, v0


def kalman_covariance_form(obs: list[Contribution], cfg: FusionConfig
                           ) -> tuple[np.ndarray, np.ndarray]:
    """The textbook covariance-form Kalman filter, same model."""
    x = np.r_[obs[0].mean, np.zeros(3)]
    p = np.zeros((6, 6))
    p[:3, :3] = R
    p[3:, 3:] = np.eye(3) * cfg.tracker_initial_velocity_std_mps ** 2
    t = obs[0].time_us
    h = np.hstack([np.eye(3), np.zeros((3, 3))])
    q2 = cfg.tracker_accel_std_mps2 ** 2
    for o in obs[1:]:
        dt = (o.time_us - t) * 1e-6
        f = np.eye(6)
        f[:3, 3:] = dt * np.eye(3)
        q = q2 * np.block([[dt ** 3 / 3 * np.eye(3), dt ** 2 / 2 * np.eye(3)],
                           [dt ** 2 / 2 * np.eye(3), dt * np.eye(3)]])
        x, p = f @ x, f @ p @ f.T + q
        s = h @ p @ h.T + R
        k = p @ h.T @ np.linalg.inv(s)
        x = x + k @ (o.mean - h @ x)
        p = (np.eye(6) - k @ h) @ p
        t = o.time_us
    return x, p


def test_information_filter_equals_covariance_kalman_filter() -> None:
    obs, _, _ = observations(1)
    cfg = FusionConfig()
    trk = TargetTracker(cfg)
    for o in obs:
        assert trk.add(o).ok
    est = trk.estimate(obs[-1].time_us)
    x, p = kalman_covariance_form(obs, cfg)
    assert np.allclose(est.mean, x, rtol=0, atol=1e-9)
    assert np.allclose(est.cov, p, rtol=0, atol=1e-9)
    assert est.n_accepted == len(obs) and est.n_rejected == 0


def test_late_out_of_order_duplicated_observations_give_the_same_track() -> None:
    obs, p0, v0 = observations(2)
    ordered = TargetTracker()
    for o in obs:
        ordered.add(o)
    rng = np.random.default_rng(9)
    shuffled = TargetTracker()
    t_query = obs[-1].time_us + 500_000
    for i in rng.permutation(len(obs)).tolist():
        shuffled.add(obs[i])
        if rng.random() < 0.3:
            assert shuffled.add(obs[i]).status == "duplicate"
        if rng.random() < 0.2:
            try:  # interleaved queries must not change the result
                shuffled.estimate(t_query)
            except FusionError:  # too few observations yet to start a track
                assert len(shuffled) < FusionConfig().tracker_init_count
    a, b = ordered.estimate(t_query), shuffled.estimate(t_query)
    assert a.mean.tobytes() == b.mean.tobytes() and a.cov.tobytes() == b.cov.tobytes()
    assert a.accepted_ids == b.accepted_ids
    truth = p0 + v0 * t_query * 1e-6
    err = np.r_[a.position_m - truth, a.velocity_mps - v0]
    assert float(err @ np.linalg.solve(a.cov, err)) < 22.5  # chi2(0.999, 6)
    assert np.linalg.norm(a.velocity_mps - v0) < 1.0


def test_tracker_gates_a_liar_and_rejects_bad_input() -> None:
    obs, _, _ = observations(4)
    trk = TargetTracker()
    for o in obs:
        trk.add(o)
    liar = Contribution.from_mean_cov(9, 0, obs[20].time_us + 1, "target",
                                      obs[20].mean + [15.0, 0, 0], R * 0.01)
    assert trk.add(liar).ok
    est = trk.estimate(obs[-1].time_us)
    assert est.rejected_ids == ((9, 0),)
    bad = trk.add(Contribution.from_mean_cov(9, 1, 0, "target", [0, 0, np.nan], R))
    assert bad.status == "invalid" and bad.error is not None and bad.error.field == "mean"
    assert trk.add(Contribution.from_mean_std(9, 2, 0, "target", [0, 0], 1.0)).status == "invalid"
    assert trk.invalid == 2
    assert trk.estimate(obs[-1].time_us).mean.tobytes() == est.mean.tobytes()
    with pytest.raises(FusionError, match="no observation"):
        trk.estimate(-1)


def test_an_outlier_first_does_not_seed_the_track() -> None:
    """One 50 m outlier before 900 good observations (the old tracker took it as its
    start, then rejected 898 of them and ended 2 km off)."""
    obs, p0, v0 = observations(5, n=900)
    first = obs[0]
    outlier = Contribution.from_mean_cov(7, 0, first.time_us - 1, "target",
                                         first.mean + [50.0, 0, 0], R)
    trk = TargetTracker()
    for o in [outlier, *obs]:
        trk.add(o)
    t = obs[-1].time_us
    est = trk.estimate(t)
    assert est.rejected_ids[0] == (7, 0) and est.n_rejected <= 5
    assert np.linalg.norm(est.position_m - (p0 + v0 * t * 1e-6)) < 1.0


def test_the_track_starts_again_after_a_streak_of_rejections() -> None:
    """The target jumps 40 m (a mis-association, a teleport): after tracker_reinit_after
    rejections the track restarts on the new observations instead of rejecting all."""
    obs, p0, v0 = observations(6, n=60)
    jump = np.array([40.0, 0.0, 0.0])
    later = [Contribution.from_mean_cov(o.source, o.seq + 100, o.time_us + 6_000_000,
                                        "target", o.mean + jump + v0 * 6.0, R) for o in obs]
    trk = TargetTracker()
    for o in obs + later:
        trk.add(o)
    t = later[-1].time_us
    est = trk.estimate(t)
    truth = p0 + v0 * t * 1e-6 + jump
    assert np.linalg.norm(est.position_m - truth) < 1.0
    # The restart begins at the first rejection of the streak: the new observations count.
    assert est.n_rejected <= 3 and est.n_accepted >= len(obs + later) - 3
    plain = TargetTracker(FusionConfig(tracker_reinit_after=10_000))
    for o in obs + later:
        plain.add(o)
    assert plain.estimate(t).n_rejected >= len(later) - 3  # without the restart: lost


def test_an_equivocated_observation_is_excluded_in_any_order() -> None:
    obs, _, _ = observations(7)
    twin = Contribution.from_mean_cov(obs[5].source, obs[5].seq, obs[5].time_us, "target",
                                      obs[5].mean + 0.3, R)
    a, b = TargetTracker(), TargetTracker()
    for o in obs:
        a.add(o)
    assert a.add(twin).status == "equivocation"
    for o in [twin, *reversed(obs)]:
        b.add(o)
    t = obs[-1].time_us
    assert a.estimate(t).mean.tobytes() == b.estimate(t).mean.tobytes()
    assert a.equivocated_ids == b.equivocated_ids == (obs[5].id,)
    assert obs[5].id not in a.estimate(t).accepted_ids


def a_pass(source: int, t0_us: int, n: int, seed: int, offset_m: float = 0.0,
           seq0: int = 0) -> list[Contribution]:
    """One drone's pass over the target (p0 + v0 t): n sightings 0.2 s apart from t0_us."""
    rng = np.random.default_rng(seed)
    p0, v0 = np.array([70.0, 30.0, 0.0]), np.array([0.0, 1.0, 0.0])
    out = []
    for k in range(n):
        t_us = t0_us + 200_000 * k
        z = p0 + v0 * t_us * 1e-6 + rng.multivariate_normal(np.zeros(3), R) + [offset_m, 0, 0]
        out.append(Contribution.from_mean_cov(source, seq0 + k, t_us, "target", z, R))
    return out


def test_a_target_seen_by_one_drone_at_a_time_still_gets_a_track() -> None:
    """The default scenario's sparse case (sim seed 1): drone 4 sees the target in two
    passes in the first 18 s, drone 1 once at 195 s and in a pass at 206 s; never two
    drones within the start window, so the old rule (two sources whenever two observe
    the target at all) never started a track."""
    obs = (a_pass(4, 3_500_000, 20, 1) + a_pass(4, 15_300_000, 13, 2, seq0=20)
           + a_pass(1, 195_000_000, 1, 3) + a_pass(1, 206_500_000, 6, 4, seq0=1))
    trk = TargetTracker()
    for o in obs:
        assert trk.add(o).ok
    t = obs[-1].time_us
    est = trk.estimate(t)
    assert est.n_rejected <= 2 and est.n_accepted >= len(obs) - 2
    truth = np.array([70.0, 30.0, 0.0]) + np.array([0.0, 1.0, 0.0]) * t * 1e-6
    assert np.linalg.norm(est.position_m - truth) < 1.5
    assert trk.estimate(obs[1].time_us).accepted_ids[0] == obs[0].id  # the first pass


def test_one_outlier_cannot_start_a_track_even_when_seen_alone() -> None:
    """A 50 m outlier first, then one drone's pass (the only source in its window): the
    outlier is never accepted and the track is the pass's. Alone, an outlier, or two
    sightings of one drone 50 m apart, start nothing."""
    good = a_pass(4, 1_000_000, 15, 5)
    outlier = Contribution.from_mean_cov(7, 0, 900_000, "target",
                                         good[0].mean + [50.0, 0, 0], R)
    trk = TargetTracker()
    for o in [outlier, *good]:
        trk.add(o)
    est = trk.estimate(good[-1].time_us)
    assert outlier.id in est.rejected_ids and outlier.id not in est.accepted_ids
    assert est.n_accepted == len(good)
    alone = TargetTracker()
    alone.add(outlier)
    alone.add(Contribution.from_mean_cov(7, 1, 1_100_000, "target",
                                         outlier.mean + [0.0, 50.0, 0], R))
    alone.add(Contribution.from_mean_cov(8, 0, 30_000_000, "target", good[0].mean, R))
    for t in (900_000, 1_100_000, 30_000_000):
        with pytest.raises(FusionError, match="no track"):
            alone.estimate(t)


def test_one_drone_cannot_start_a_track_against_another_seeing_it_at_once() -> None:
    """Two drones in the same window disagree by 20 m: neither starts the track alone."""
    a, b = a_pass(1, 1_000_000, 10, 6), a_pass(2, 1_100_000, 10, 7, offset_m=20.0)
    trk = TargetTracker()
    for o in a + b:
        trk.add(o)
    with pytest.raises(FusionError, match="no track"):
        trk.estimate(b[-1].time_us)
