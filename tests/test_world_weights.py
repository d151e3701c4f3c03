"""How one drone's repeated looks at a tag are weighed in the fused map (world.build).

A drone's n looks at one tag share its frame error G on top of their own errors C_i. The
world build hands each look to the ledger as alpha C_i (`_group_covs`):

- within the drone the weights stay its own map's C-weights, so on a tag only that drone
  saw the fused map *is* its own map (the n G-per-look rule flattened them: the
  fused map lost to a GPS drone's own on its tags);
- together the looks are worth at most one frame's error: the drone's fused covariance
  is never below S + G however many looks it sends (S = (sum C_i^-1)^-1), and equal to it
  in one direction (no more conservative than it must be);
- a look with a bad value is refused and counted, and leaves the others' weights alone.
"""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.fusion import FusionConfig
from droneswarm.mavlink.events import Observation
from droneswarm.world.build import (
    DroneFrame,
    WorldBuildConfig,
    _fuse_tags,
    _group_covs,
    _tag_batch,
    _world_obs,
    _world_obs_many,
)

CFG = WorldBuildConfig()
FUSION = FusionConfig()
TAG_M = np.array([12.0, -4.0, 0.0])


def _spd(rng: np.random.Generator, scale_m: float) -> np.ndarray:
    """A random (3, 3) SPD matrix with standard deviations around scale_m."""
    a = rng.normal(size=(3, 3))
    q, _ = np.linalg.qr(a)
    d = (scale_m * rng.uniform(0.3, 3.0, size=3)) ** 2
    return (q * d) @ q.T


def _looks(rng: np.random.Generator, n: int, tag: int = 5, start_seq: int = 0,
           noise: bool = True) -> list[Observation]:
    """n looks at TAG_M (local = world here) with varied covariances, errors drawn from them."""
    out = []
    for i in range(n):
        cov = _spd(rng, rng.uniform(0.05, 0.4))
        err = rng.multivariate_normal(np.zeros(3), cov) if noise else np.zeros(3)
        out.append(Observation(source=1, seq=start_seq + i, time_us=1_000 * (i + 1),
                               kind="tag", object_id=tag, position_local_m=TAG_M + err,
                               cov_m2=cov, drone_position_local_m=np.zeros(3),
                               drone_yaw_rad=0.0))
    return out


def _frame(sigma_m: float) -> DroneFrame:
    return DroneFrame(np.eye(4), np.eye(3) * sigma_m**2)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(n=st.integers(1, 60), seed=st.integers(0, 10_000), g_m=st.floats(0.0, 0.5))
def test_looks_keep_their_own_weights_and_count_one_frame_at_most(
    n: int, seed: int, g_m: float
) -> None:
    rng = np.random.default_rng(seed)
    own = np.array([_spd(rng, rng.uniform(0.02, 0.5)) for _ in range(n)])
    frame = np.array([_spd(rng, g_m) if g_m > 0 else np.zeros((3, 3)) for _ in range(n)])
    covs = _group_covs(own, frame)
    ratio = covs / own
    alpha = float(ratio[0, 0, 0])
    assert alpha >= 1.0
    assert np.allclose(ratio, alpha, rtol=1e-12)  # one scale: the drone's own weights
    s_m2 = np.linalg.inv(np.linalg.inv(own).sum(axis=0))
    target = s_m2 + frame.mean(axis=0)  # what the looks are worth together
    gap = np.linalg.eigvalsh(alpha * s_m2 - target)
    tol = 1e-9 * float(np.abs(target).max())
    assert gap[0] >= -tol  # never more information than S + G, in any direction
    assert abs(gap[0]) <= max(tol, 1e-9 * alpha * float(np.abs(s_m2).max()))  # tight


def test_a_tag_one_drone_saw_is_fused_to_that_drones_own_estimate() -> None:
    rng = np.random.default_rng(7)
    looks = _looks(rng, 40)
    inputs = {1: SimpleNamespace(observations=tuple(looks))}
    ledger, invalid = _fuse_tags(inputs, {1: _frame(0.03)}, FUSION, CFG)  # type: ignore[arg-type]
    assert invalid == {}
    b = ledger.beliefs()[("tag", 5)]
    assert b.n_accepted == 40 and b.n_rejected == 0
    # its own map: the information-weighted mean of its looks (covariance + the floor)
    floor = CFG.obs_std_floor_m**2 * np.eye(3)
    info = [np.linalg.inv(o.cov_m2 + floor) for o in looks]
    own = np.linalg.solve(np.sum(info, axis=0),
                          np.sum([i @ o.position_local_m for i, o in zip(info, looks, strict=True)],
                                 axis=0))
    assert np.allclose(b.mean, own, atol=1e-9)
    # the rule it replaces (n G added to every look) weighs the same looks differently
    flat = [np.linalg.inv(o.cov_m2 + floor + 40 * 0.03**2 * np.eye(3)) for o in looks]
    old = np.linalg.solve(np.sum(flat, axis=0),
                          np.sum([i @ o.position_local_m for i, o in zip(flat, looks, strict=True)],
                                 axis=0))
    assert np.linalg.norm(old - own) > 1e-3


def test_many_looks_never_beat_the_frames_own_error() -> None:
    """However many looks a drone sends of one tag, its fused covariance stays above the
    frame's: 2,000 looks through a 10 cm frame are still worth 10 cm."""
    rng = np.random.default_rng(3)
    looks = _looks(rng, 2000, noise=False)
    inputs = {1: SimpleNamespace(observations=tuple(looks))}
    ledger, _ = _fuse_tags(inputs, {1: _frame(0.10)}, FUSION, CFG)  # type: ignore[arg-type]
    cov = ledger.beliefs()[("tag", 5)].cov
    assert np.linalg.eigvalsh(cov - 0.10**2 * np.eye(3))[0] >= -1e-12


def test_per_keyframe_frame_covariances_count_through_their_mean() -> None:
    """A merged drone's looks carry their own keyframe's covariance; the group takes their
    mean as the shared frame error, so a tight keyframe does not make the tag tight."""
    rng = np.random.default_rng(11)
    looks = _looks(rng, 10)
    times = np.array([o.time_us for o in looks], dtype=np.int64)
    kf_cov = np.array([np.eye(3) * (0.01 if i < 5 else 0.3) ** 2 for i in range(10)])
    corr = np.repeat(np.eye(4)[None], 10, axis=0)
    frame = DroneFrame(np.eye(4), np.eye(3) * 0.3**2, times, corr, kf_cov)
    _means, covs = _tag_batch(looks, frame, CFG)
    together = np.linalg.inv(np.linalg.inv(covs).sum(axis=0))
    assert np.linalg.eigvalsh(together - kf_cov.mean(axis=0))[0] >= -1e-12


def test_a_bad_look_is_refused_and_counted_and_the_rest_keep_their_weights() -> None:
    rng = np.random.default_rng(5)
    good = _looks(rng, 12)
    other = _looks(rng, 6, tag=9, start_seq=100)
    bad_cov = replace(good[3], seq=50, time_us=50_000, cov_m2=np.full((3, 3), np.nan))
    bad_pos = replace(good[4], seq=51, time_us=51_000,
                      position_local_m=np.array([np.nan, 0.0, 0.0]))
    frame = {1: _frame(0.05)}
    clean, _ = _fuse_tags({1: SimpleNamespace(observations=tuple(good + other))},  # type: ignore[arg-type]
                          frame, FUSION, CFG)
    dirty, invalid = _fuse_tags(
        {1: SimpleNamespace(observations=tuple(good + [bad_cov, bad_pos] + other))},  # type: ignore[arg-type]
        frame, FUSION, CFG)
    assert invalid == {1: 2}
    for key in (("tag", 5), ("tag", 9)):
        a, b = clean.beliefs()[key], dirty.beliefs()[key]
        assert a.n_accepted == b.n_accepted
        assert np.array_equal(a.mean, b.mean) and np.array_equal(a.cov, b.cov)


def test_a_second_drone_adds_its_frame_worth_not_its_look_count() -> None:
    """A GPS drone (3 cm frame) and a GPS-denied one (20 cm frame) with 5x its looks:
    the fused information is the two groups' sum, and the denied drone's share of it is
    at most what one 20 cm frame is worth beside the GPS drone's, not its look count."""
    rng = np.random.default_rng(2)
    gps = _looks(rng, 20, noise=False)
    denied = [replace(o, source=3) for o in _looks(rng, 100, noise=False)]
    inputs = {1: SimpleNamespace(observations=tuple(gps)),
              3: SimpleNamespace(observations=tuple(denied))}
    frames = {1: _frame(0.03), 3: _frame(0.20)}
    ledger, _ = _fuse_tags(inputs, frames, FUSION, CFG)  # type: ignore[arg-type]
    total = np.linalg.inv(ledger.beliefs()[("tag", 5)].cov)
    alone, _ = _fuse_tags({3: inputs[3]}, {3: frames[3]}, FUSION, CFG)  # type: ignore[arg-type]
    denied_info = np.linalg.inv(alone.beliefs()[("tag", 5)].cov)
    assert np.linalg.eigvalsh(np.linalg.inv(denied_info) - 0.20**2 * np.eye(3))[0] >= -1e-12
    gps_alone, _ = _fuse_tags({1: inputs[1]}, {1: frames[1]}, FUSION, CFG)  # type: ignore[arg-type]
    gps_info = np.linalg.inv(gps_alone.beliefs()[("tag", 5)].cov)
    assert np.allclose(total, gps_info + denied_info)  # two drones: two groups' worth
    frame_info = np.trace(np.eye(3) / 0.20**2)
    share = np.trace(denied_info) / np.trace(total)
    assert share <= frame_info / (frame_info + np.trace(gps_info)) * (1 + 1e-9)


def _random_frame(rng: np.random.Generator, seed: int, n_kf: int) -> DroneFrame:
    """A merged frame (n_kf per-keyframe corrections and covariances) or a rigid one."""
    if n_kf:
        from scipy.spatial.transform import Rotation

        times = np.sort(rng.integers(0, 40, n_kf)) * 500
        corr = np.repeat(np.eye(4)[None], n_kf, axis=0)
        corr[:, :3, :3] = Rotation.random(n_kf, random_state=seed).as_matrix()
        corr[:, :3, 3] = rng.normal(0, 50, (n_kf, 3))
        kf_cov = np.array([_spd(rng, 0.1) for _ in range(n_kf)])
        return DroneFrame(np.eye(4), np.eye(3) * 0.3**2, times.astype(np.int64), corr, kf_cov)
    t = np.eye(4)
    t[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    t[:3, 3] = rng.normal(0, 50, 3)
    return DroneFrame(t, _spd(rng, 0.1))


def _tag_batch_one_by_one(tags: list[Observation], frame: DroneFrame
                          ) -> tuple[np.ndarray, np.ndarray]:
    """_tag_batch as written before it was vectorised: one look at a time."""
    from droneswarm.world.build import _framed

    n = len(tags)
    means, own, fcov = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty((n, 3, 3))
    for i, obs in enumerate(tags):
        means[i], camera_m2 = _framed(obs, frame)
        own[i] = camera_m2 + CFG.obs_std_floor_m**2 * np.eye(3)
        fcov[i] = frame.cov_at(obs.time_us)
    covs = own + fcov
    groups: dict[int, list[int]] = {}
    for i, obs in enumerate(tags):
        c = own[i]
        if (np.all(np.isfinite(means[i])) and np.all(np.isfinite(c))
                and np.allclose(c, c.T, rtol=1e-9, atol=1e-15)
                and np.linalg.eigvalsh(c)[0] > 0.0):
            groups.setdefault(obs.object_id, []).append(i)
    for tag in sorted(groups):
        idx = np.array(groups[tag])
        covs[idx] = _group_covs(own[idx], fcov[idx])
    return means, covs


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 80), n_kf=st.integers(0, 12),
       n_bad=st.integers(0, 3))
def test_the_batched_framing_gives_the_one_by_one_bits(seed: int, n: int, n_kf: int,
                                                       n_bad: int) -> None:
    # a merged frame (per-keyframe corrections, looks between, before, after and at the
    # keyframe times, ties included) or a rigid one (n_kf 0); some looks broken
    rng = np.random.default_rng(seed)
    looks = [replace(o, object_id=int(rng.integers(0, 4)),
                     time_us=int(rng.integers(0, 40)) * 500)
             for o in _looks(rng, n)]
    for _ in range(n_bad):
        i = int(rng.integers(0, n))
        bad = rng.choice(["nan_pos", "nan_cov", "asym", "neg"])
        c = np.array(looks[i].cov_m2)
        if bad == "nan_pos":
            looks[i] = replace(looks[i], position_local_m=np.array([np.nan, 0.0, 0.0]))
        elif bad == "nan_cov":
            looks[i] = replace(looks[i], cov_m2=np.full((3, 3), np.nan))
        elif bad == "asym":
            c[0, 1] += 0.01
            looks[i] = replace(looks[i], cov_m2=c)
        else:
            looks[i] = replace(looks[i], cov_m2=-c)
    frame = _random_frame(rng, seed, n_kf)
    want_means, want_covs = _tag_batch_one_by_one(looks, frame)
    means, covs = _tag_batch(looks, frame, CFG)
    assert means.tobytes() == want_means.tobytes()
    assert covs.tobytes() == want_covs.tobytes()


@settings(max_examples=80, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 120), n_drones=st.integers(1, 4),
       n_kf=st.integers(0, 12), n_bad=st.integers(0, 3))
def test_the_streams_batched_framing_gives_world_obs_bits(seed: int, n: int, n_drones: int,
                                                          n_kf: int, n_bad: int) -> None:
    """The world stream frames a version's new tag looks with _world_obs_many: the same
    bits as _world_obs look by look, for looks of several drones interleaved (rigid and
    merged frames, looks before, between, at and after the keyframes, shared-frame counts
    of 1 to 50, broken looks handed on as they are for the ledger to refuse)."""
    rng = np.random.default_rng(seed)
    frames = {s: _random_frame(rng, seed + s, n_kf if s % 2 else 0)
              for s in range(1, n_drones + 1)}
    rows = []
    for o in _looks(rng, n):
        s = int(rng.integers(1, n_drones + 1))
        rows.append((s, replace(o, source=s, object_id=int(rng.integers(0, 4)),
                                time_us=int(rng.integers(0, 40)) * 500),
                     int(rng.integers(1, 51))))
    for _ in range(n_bad):
        i = int(rng.integers(0, n))
        s, o, k = rows[i]
        bad = rng.choice(["nan_pos", "inf_cov", "neg"])
        if bad == "nan_pos":
            o = replace(o, position_local_m=np.array([np.nan, 0.0, 0.0]))
        elif bad == "inf_cov":
            o = replace(o, cov_m2=np.full((3, 3), np.inf))
        else:
            o = replace(o, cov_m2=-np.asarray(o.cov_m2))
        rows[i] = (s, o, k)
    with np.errstate(invalid="ignore"):  # inf x 0 in a broken look's products
        one = [_world_obs(o, frames[s], k, CFG) for s, o, k in rows]
        means, covs = _world_obs_many(rows, frames, CFG)
    assert means.tobytes() == np.array([m for m, _c in one]).tobytes()
    assert covs.tobytes() == np.array([c for _m, c in one]).tobytes()
