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
