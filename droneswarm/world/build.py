"""build_world: the world model as a pure function of the drones' contributions.

Given every drone's inputs (submap, observations, GPS/odometry pairs) it (1) fixes the
frames of drones that have GPS, (2) merges all submaps in one robust pose graph
(droneswarm.mapping) to align the GPS-denied drones and correct drift, (3) moves every
tag observation into the world frame and fuses them in one exactly-once, gated ledger
(droneswarm.fusion), (4) excludes the landmark evidence of drones the ledger quarantines
from the map and repeats once, and (5) tracks targets from the same observations.

No clock, no I/O, no arrival order: the same inputs give a bit-identical WorldModel,
which is what makes replay reproduce a live run. It runs in a worker process during a
flight (see supervisor.py), so everything in and out is picklable.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from droneswarm.fusion import Contribution, FusionConfig, FusionError, Ledger, TargetTracker
from droneswarm.geo import GeoOrigin
from droneswarm.mapping import MapMerger, MappingConfig, MappingError, MergeResult, Submap
from droneswarm.mavlink.events import Observation
from droneswarm.world.mergelog import MergeRunner, Solved
from droneswarm.world.model import DroneEstimate, LandmarkEstimate, TargetEstimate, WorldModel
from droneswarm.world.records import DroneInputs


@dataclass(frozen=True)
class WorldBuildConfig:
    """How observations become world contributions. Std values in metres."""

    gps_min_samples: int = 5  # GPS/odometry pairs before a drone's frame counts as known
    gps_frame_min_sigma_m: float = 0.03  # floor on a GPS frame's translation sigma
    gps_frame_sigma_rad: float = 0.02  # rotation sigma (GPS local frames are north-aligned)
    frame_sigma_m: float = 0.1  # floor on a merged (GPS-denied) frame's sigma
    gps_every_keyframe: bool = True  # GPS-aided odometry does not drift: pin every keyframe
    obs_std_floor_m: float = 0.02  # no observation is trusted beyond this
    exclude_faulty_from_map: bool = True  # drop quarantined drones' tags from the merge


@dataclass(frozen=True)
class BuildSettings:
    """The sections of the settings a world build reads (SwarmSettings.build)."""

    world: WorldBuildConfig = field(default_factory=WorldBuildConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)


@dataclass(frozen=True)
class WorldBuild:
    """A world model and the evidence behind it."""

    world: WorldModel
    world_from_local: Mapping[int, np.ndarray]  # sysid -> (4, 4), now (latest keyframe)
    merge: MergeResult | None
    frames: Mapping[int, DroneFrame] = field(default_factory=dict)
    excluded_from_map: tuple[int, ...] = ()
    accepted: Mapping[int, int] = field(default_factory=dict)  # per drone
    rejected: Mapping[int, int] = field(default_factory=dict)
    invalid: Mapping[int, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class DroneFrame:
    """How one drone's local observations map into the world.

    Either one rigid transform (GPS drones: `world_from_local`), or per-keyframe
    corrections from the merge (`kf_times_us` (N,), `corrections` (N, 4, 4) world_from_local
    at each keyframe) that undo odometry drift. `frame_cov_m2` (3, 3): uncertainty of the
    frame itself (at the latest keyframe), shared by all of the drone's observations;
    `kf_cov_m2` (N, 3, 3), when given: the same at each keyframe (the merge's marginal
    there: a drone's frame is far better known where it saw shared tags than where it
    landed after drifting).
    """

    world_from_local: np.ndarray
    frame_cov_m2: np.ndarray
    kf_times_us: np.ndarray | None = None
    corrections: np.ndarray | None = None
    kf_cov_m2: np.ndarray | None = None

    def _index(self, time_us: int) -> int | None:
        """The keyframe nearest time_us (the earlier on a tie, as LocalMap attaches)."""
        if self.kf_times_us is None or self.corrections is None or not len(self.kf_times_us):
            return None
        i = int(np.searchsorted(self.kf_times_us, time_us))
        if i <= 0:
            return 0
        if i >= len(self.kf_times_us):
            return len(self.kf_times_us) - 1
        before = time_us - self.kf_times_us[i - 1] <= self.kf_times_us[i] - time_us
        return i - 1 if before else i

    def _indices(self, times_us: np.ndarray) -> np.ndarray | None:
        """_index of every time in times_us (n,) at once: (n,) keyframe indices."""
        if self.kf_times_us is None or self.corrections is None or not len(self.kf_times_us):
            return None
        kf = self.kf_times_us
        i = np.searchsorted(kf, times_us)
        inner = (i > 0) & (i < len(kf))
        j = np.clip(i, 1, len(kf) - 1)
        before = inner & (times_us - kf[j - 1] <= kf[j] - times_us)
        return np.where(i <= 0, 0, np.where(i >= len(kf), len(kf) - 1,
                                             np.where(before, i - 1, i)))

    def at_many(self, times_us: np.ndarray) -> np.ndarray:
        """(n, 4, 4): `at` of every time in times_us (n,)."""
        i = self._indices(times_us)
        if i is None or self.corrections is None:
            return np.broadcast_to(self.world_from_local, (len(times_us), 4, 4))
        return self.corrections[i]

    def cov_at_many(self, times_us: np.ndarray) -> np.ndarray:
        """(n, 3, 3): `cov_at` of every time in times_us (n,)."""
        i = self._indices(times_us)
        if i is None or self.kf_cov_m2 is None:
            return np.broadcast_to(self.frame_cov_m2, (len(times_us), 3, 3))
        return self.kf_cov_m2[i]

    def at(self, time_us: int) -> np.ndarray:
        """world_from_local (4, 4) for an observation made at time_us."""
        i = self._index(time_us)
        return self.world_from_local if i is None or self.corrections is None \
            else self.corrections[i]

    def cov_at(self, time_us: int) -> np.ndarray:
        """(3, 3) m^2: the frame's uncertainty for an observation made at time_us."""
        i = self._index(time_us)
        return self.frame_cov_m2 if i is None or self.kf_cov_m2 is None else self.kf_cov_m2[i]


def gps_frame(
    offsets_m: np.ndarray, min_samples: int, min_sigma_m: float
) -> tuple[np.ndarray, float] | None:
    """(world_from_local (4, 4), sigma_m) of a GPS drone from (K, 3) GPS-minus-odometry
    offsets (the median; sigma from the spread), or None with fewer than min_samples."""
    k = offsets_m.shape[0]
    if k < min_samples:
        return None
    t = np.median(offsets_m, axis=0)
    T = np.eye(4)
    T[:3, 3] = t
    spread = float(np.max(np.std(offsets_m[:, :2], axis=0)))
    sigma = max(min_sigma_m, 1.2533 * spread / np.sqrt(k))  # std of a median
    return T, sigma


def _position_cov(pose_cov: np.ndarray | None, rot: np.ndarray,
                  floor_m2: np.ndarray) -> np.ndarray | None:
    """(3, 3) world-frame position covariance of a Pose3 marginal (6, 6) whose translation
    block is in the pose's body frame (rotation rot (3, 3) into the world), plus floor_m2;
    None when the marginal is missing or not a Pose3's."""
    if pose_cov is None:
        return None
    c = np.asarray(pose_cov, dtype=float)
    if c.shape != (6, 6):
        return None
    return floor_m2 + rot @ c[3:, 3:] @ rot.T


def _merged_frame(sysid: int, inp: DroneInputs, merge: MergeResult,
                  cfg: WorldBuildConfig) -> DroneFrame:
    T = np.asarray(merge.world_from_local[sysid], dtype=float)
    floor = np.eye(3) * cfg.frame_sigma_m**2
    kw = merge.keyframe_poses_world.get(sysid)
    kt = merge.keyframe_times_us.get(sysid)
    local = inp.submap.kf_poses
    last_rot = np.asarray(kw)[-1, :3, :3] if kw is not None and len(kw) else T[:3, :3]
    latest = _position_cov(merge.latest_pose_cov.get(sysid), last_rot, floor)
    cov = floor if latest is None else latest
    if kw is None or kt is None or len(kw) != len(local) or not len(kw):
        return DroneFrame(T, cov)
    kw = np.asarray(kw)
    corr = kw @ np.linalg.inv(local)
    return DroneFrame(T, cov, np.asarray(kt, dtype=np.int64), corr,
                      _keyframe_covs(merge.observed_pose_cov.get(sysid, {}), kw, cov, floor))


def _keyframe_covs(observed: Mapping[int, np.ndarray], kf_world: np.ndarray,
                   latest_m2: np.ndarray, floor_m2: np.ndarray) -> np.ndarray:
    """(N, 3, 3) frame covariance per keyframe: the merge's marginal at the keyframes that
    hold tag observations, and at their neighbours (an observation is attached to the
    keyframe open when it arrived, but framed by the one nearest in time, which may be
    the next); the latest keyframe's elsewhere. kf_world (N, 4, 4)."""
    n = len(kf_world)
    own = {k: c for k, pc in sorted(observed.items()) if 0 <= k < n
           and (c := _position_cov(pc, kf_world[k, :3, :3], floor_m2)) is not None}
    out = np.repeat(latest_m2[None], n, axis=0)
    for k in range(n):
        src = next((j for j in (k, k - 1, k + 1) if j in own), None)
        if src is not None:
            out[k] = own[src]
    return out


MERGE_FAILED = "map merge failed: "  # how a merge that did not solve says why

# sysid, world_from_local, sigma m, sigma rad, on every keyframe (not only the first)
FramePriorArgs = tuple[int, np.ndarray, float, float, bool]


def merge_submaps(submaps: tuple[Submap, ...], priors: tuple[FramePriorArgs, ...],
                  mapping_config: MappingConfig) -> Solved:
    """The robust batch merge of `submaps` (sysid order) with GPS frame priors: a pure
    function of picklable arguments, so it can run in another process (GTSAM holds the
    GIL while it solves)."""
    merger = MapMerger(mapping_config)
    for sysid, T, sigma_m, sigma_rad, every_keyframe in priors:
        merger.set_frame_prior(sysid, T, sigma_m, sigma_rad, every_keyframe)
    for sub in submaps:
        merger.add_submap(sub)
    try:
        return merger.optimize(incremental=False), ""
    except MappingError as exc:
        return None, f"{MERGE_FAILED}{exc}"


def _direct(fn: Callable[..., Solved], *args: object
            ) -> Solved:
    return fn(*args)


def _merge(
    inputs: Mapping[int, DroneInputs],
    gps: Mapping[int, tuple[np.ndarray, float]],
    mapping_config: MappingConfig,
    cfg: WorldBuildConfig,
    exclude: frozenset[int],
    run: MergeRunner = _direct,
) -> Solved:
    priors: list[FramePriorArgs] = []
    submaps: list[Submap] = []
    for sysid in sorted(inputs):
        if sysid in exclude or not inputs[sysid].mapped:
            continue
        if sysid in gps:
            T, sigma = gps[sysid]
            priors.append((sysid, T, sigma, cfg.gps_frame_sigma_rad, cfg.gps_every_keyframe))
        submaps.append(inputs[sysid].submap)
    if not submaps:
        return None, "no submaps to merge"
    return run(merge_submaps, tuple(submaps), tuple(priors), mapping_config)


def _frames(
    inputs: Mapping[int, DroneInputs],
    gps: Mapping[int, tuple[np.ndarray, float]],
    merge: MergeResult | None,
    cfg: WorldBuildConfig,
) -> dict[int, DroneFrame]:
    """GPS drones keep their GPS frame (absolute, drift-free); the others take the merge's."""
    frames: dict[int, DroneFrame] = {}
    for sysid in sorted(inputs):
        if sysid in gps:
            T, sigma = gps[sysid]
            frames[sysid] = DroneFrame(T, np.eye(3) * sigma**2)
        elif merge is not None and merge.frame_known.get(sysid, False):
            frames[sysid] = _merged_frame(sysid, inputs[sysid], merge, cfg)
    return frames


def _world_obs(
    obs: Observation, frame: DroneFrame, n_same: int, cfg: WorldBuildConfig
) -> tuple[np.ndarray, np.ndarray]:
    """An observation in the world frame. Its drone's n_same observations of the same object
    share one frame error, so each carries n_same x the frame covariance: together they
    are then worth at most one frame's information (a conservative, set-determined rule).
    The world stream frames new observations between epochs this way, one at a time; the
    batch build frames each drone's looks at a tag together (`_tag_batch`), which keeps
    the drone's own weights among them."""
    mean, camera_m2 = _framed(obs, frame)
    cov = camera_m2 + n_same * frame.cov_at(obs.time_us) + cfg.obs_std_floor_m**2 * np.eye(3)
    return mean, cov


_BATCH_MIN_LOOKS = 6  # fewer looks of one drone are framed one by one (bench/framing.py)


def _world_obs_many(rows: Sequence[tuple[int, Observation, int]],
                    frames: Mapping[int, DroneFrame], cfg: WorldBuildConfig
                    ) -> tuple[np.ndarray, np.ndarray]:
    """`_world_obs` of every row (sysid, observation, n_same), framed one drone at a time
    with batched products: (n, 3) means and (n, 3, 3) covariances, row order. The same
    bits as `_world_obs` row by row (the same products, association and sums in the same
    order; a test holds them): the world stream frames each version's new tag looks so,
    where one call per look was a third of an adoption's catch-up (41,711 looks, 1.4 s).
    A drone with fewer than _BATCH_MIN_LOOKS looks is framed look by look: an ordinary
    version holds one or two per drone, and a batch's fixed cost is several looks'."""
    n = len(rows)
    means, covs = np.empty((n, 3)), np.empty((n, 3, 3))
    by_drone: dict[int, list[int]] = {}
    for i, (s, _o, _n) in enumerate(rows):
        by_drone.setdefault(s, []).append(i)
    floor = cfg.obs_std_floor_m**2 * np.eye(3)
    for s, idx in by_drone.items():
        frame = frames[s]
        if len(idx) < _BATCH_MIN_LOOKS:  # a batch's fixed cost is a few looks' worth
            for i in idx:
                means[i], covs[i] = _world_obs(rows[i][1], frame, rows[i][2], cfg)
            continue
        means[idx], camera_m2, frame_m2 = _framed_many([rows[i][1] for i in idx], frame)
        n_same = np.array([rows[i][2] for i in idx], dtype=float)
        covs[idx] = camera_m2 + n_same[:, None, None] * frame_m2 + floor
    return means, covs


def _framed_many(looks: Sequence[Observation], frame: DroneFrame
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_framed` of one drone's n looks at once, plus the frame covariance at each: (n, 3)
    world means, (n, 3, 3) camera covariances rotated into the world, (n, 3, 3) frame
    covariances. Batched matmuls: the same bits as `_framed` one look at a time (a test
    holds them)."""
    times = np.array([o.time_us for o in looks], dtype=np.int64)
    pos = np.array([o.position_local_m for o in looks], dtype=float).reshape(-1, 3)
    cam = np.array([o.cov_m2 for o in looks], dtype=float).reshape(-1, 3, 3)
    T = frame.at_many(times)
    R = T[:, :3, :3]
    means = (R @ pos[:, :, None])[:, :, 0] + T[:, :3, 3]
    return means, R @ cam @ np.swapaxes(R, 1, 2), frame.cov_at_many(times)


def _framed(obs: Observation, frame: DroneFrame) -> tuple[np.ndarray, np.ndarray]:
    """(3,) world mean and (3, 3) camera covariance of one look, rotated into the world
    by the frame at its time (no floor, no frame error)."""
    T = frame.at(obs.time_us)
    R = T[:3, :3]
    return R @ obs.position_local_m + T[:3, 3], R @ obs.cov_m2 @ R.T


def _group_covs(covs_m2: np.ndarray, frame_m2: np.ndarray) -> np.ndarray:
    """(n, 3, 3) world covariances for one drone's n looks at one tag, from their own
    (n, 3, 3) `covs_m2` (camera and floor) and the (n, 3, 3) frame covariances `frame_m2`
    at each look.

    The looks share one frame error (covariance G, their mean frame covariance) on top of
    independent errors C_i. The best estimate from them is the C-weighted mean, with
    covariance S + G, S = (sum C_i^-1)^-1. Each look therefore carries alpha C_i, alpha =
    1 + the largest eigenvalue of S^-1 G: the fused weights within the drone stay the
    C-weights of its own map, and together the looks are worth at most (S + G)^-1 in
    every direction (alpha S >= S + G). Adding the frame covariance to each look instead
    (n G each) flattens the weights, so a drone's own map beat the fused one on its tags.
    """
    info = np.linalg.inv(covs_m2)
    s_m2 = np.linalg.inv(info.sum(axis=0))
    g_m2 = frame_m2.mean(axis=0)
    # largest generalised eigenvalue of (G, S): of L^-1 G L^-T with S = L L^T
    low = np.linalg.cholesky(0.5 * (s_m2 + s_m2.T))
    w = np.linalg.solve(low, np.linalg.solve(low, g_m2).T)
    alpha = 1.0 + max(0.0, float(np.linalg.eigvalsh(0.5 * (w + w.T))[-1]))
    return alpha * covs_m2


def _tag_batch(tags: list[Observation], frame: DroneFrame, cfg: WorldBuildConfig
               ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) world means and (n, 3, 3) covariances of one drone's n tag looks (seq
    order), with the shared frame error of each tag's looks taken once (`_group_covs`).
    A look with a non-finite value or a covariance that is not positive definite is left
    out of its tag's group and handed on as it is, for the ledger to refuse and count."""
    means, camera_m2, fcov = _framed_many(tags, frame)
    own = camera_m2 + cfg.obs_std_floor_m**2 * np.eye(3)
    covs = own + fcov  # what the ledger is handed for a look it will refuse
    ids = np.array([o.object_id for o in tags], dtype=np.int64)
    usable = _usable_many(means, own)
    for tag in np.unique(ids[usable]).tolist():
        idx = np.flatnonzero(usable & (ids == tag))
        covs[idx] = _group_covs(own[idx], fcov[idx])
    return means, covs


def _usable_many(means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """(n,) bool: a finite mean (n, 3) and a finite, symmetric positive definite covariance
    (n, 3, 3) (symmetric as np.allclose(c, c.T, rtol=1e-9, atol=1e-15) says)."""
    ok = np.isfinite(means).all(axis=1) & np.isfinite(covs).all(axis=(1, 2))
    ct = np.swapaxes(covs, 1, 2)
    with np.errstate(invalid="ignore"):
        ok &= (np.abs(covs - ct) <= 1e-15 + 1e-9 * np.abs(ct)).all(axis=(1, 2))
    if ok.any():
        ok[ok] = np.linalg.eigvalsh(covs[ok])[:, 0] > 0.0
    return ok


def _fuse_tags(
    inputs: Mapping[int, DroneInputs],
    frames: Mapping[int, DroneFrame],
    fusion_config: FusionConfig,
    cfg: WorldBuildConfig,
) -> tuple[Ledger, dict[int, int]]:
    """Every tag observation of the drones with a frame, one columnar batch per drone."""
    ledger = Ledger(fusion_config)
    invalid: dict[int, int] = {}
    for sysid in sorted(frames):
        frame = frames[sysid]
        tags = [obs for obs in inputs[sysid].observations if obs.kind == "tag"]
        if not tags:
            continue
        means, covs = _tag_batch(tags, frame, cfg)
        res = ledger.add_arrays(
            sysid, np.array([o.seq for o in tags], dtype=np.int64),
            np.array([o.time_us for o in tags], dtype=np.int64),
            [("tag", o.object_id) for o in tags], means, covs)
        if res.invalid:
            invalid[sysid] = invalid.get(sysid, 0) + res.invalid
    return ledger, invalid


@dataclass
class TargetState:
    """Per-target trackers and the latest observation time, fed one observation at a time
    (a TargetTracker is a function of the set it holds; appending in time order is cheap)."""

    trackers: dict[int, TargetTracker] = field(default_factory=dict)
    latest_us: dict[int, int] = field(default_factory=dict)

    def add(self, sysid: int, obs: Observation, frame: DroneFrame,
            fusion_config: FusionConfig, cfg: WorldBuildConfig) -> None:
        # a moving target is seen at different places: its frame errors are not the
        # same landmark's, so each observation carries the frame covariance once
        mean, cov = _world_obs(obs, frame, 1, cfg)
        tr = self.trackers.get(obs.object_id)
        if tr is None:
            tr = self.trackers[obs.object_id] = TargetTracker(fusion_config)
        try:
            tr.add(Contribution.from_mean_cov(sysid, obs.seq, obs.time_us,
                                              ("target", obs.object_id), mean, cov))
        except FusionError:
            return
        self.latest_us[obs.object_id] = max(self.latest_us.get(obs.object_id, 0), obs.time_us)

    def estimates(self) -> dict[int, TargetEstimate]:
        out: dict[int, TargetEstimate] = {}
        for tid in sorted(self.trackers):
            if tid not in self.latest_us:
                continue
            t = self.latest_us[tid]
            try:
                tr = self.trackers[tid]
                est = tr.estimate(t)
            except FusionError:
                continue
            out[tid] = TargetEstimate(tid, t, est.position_m, est.velocity_mps, est.cov,
                                      est.n_accepted, est.n_rejected, len(tr.equivocated_ids),
                                      tr.late_observations, tr.refilters)
        return out


def quarantined_drones(ledger: Ledger) -> frozenset[int]:
    """The drones (integer sources) the ledger quarantines."""
    return frozenset(s for s in ledger.quarantined_sources() if isinstance(s, int))


def _targets(
    inputs: Mapping[int, DroneInputs],
    frames: Mapping[int, DroneFrame],
    fusion_config: FusionConfig,
    cfg: WorldBuildConfig,
    faulty: frozenset[int],
) -> TargetState:
    state = TargetState()
    for sysid in sorted(frames):
        if sysid in faulty:
            continue
        for obs in inputs[sysid].observations:
            if obs.kind == "target":
                state.add(sysid, obs, frames[sysid], fusion_config, cfg)
    return state


def _frame_reason(sysid: int, gps: Mapping[int, object], merge: MergeResult | None) -> str:
    """Why the merge could not align (or doubted) a GPS-denied drone's frame, or ""."""
    if sysid in gps or merge is None:
        return ""
    return merge.frame_reasons.get(sysid, "")


def _frame_notes(inputs: Mapping[int, DroneInputs], gps: Mapping[int, object],
                 frames: Mapping[int, DroneFrame], merge: MergeResult | None) -> list[str]:
    """One note per GPS-denied drone the merge left unaligned (its tags are not in the
    map) or aligned with a doubt, saying why."""
    out = []
    for s in sorted(inputs):
        why = _frame_reason(s, gps, merge)
        if why:
            state = "in doubt" if s in frames else "not aligned, its tags are not in the map"
            out.append(f"drone {s} frame {state}: {why}")
    return out


@dataclass
class BatchState:
    """Everything a batch build computes from the whole set: frames, the fused ledger, the
    target trackers, and the robust decisions (which drones are out of the map)."""

    merge: MergeResult | None
    frames: dict[int, DroneFrame]
    ledger: Ledger
    invalid: dict[int, int]
    faulty: frozenset[int]
    exclude: frozenset[int]
    targets: TargetState
    notes: tuple[str, ...]
    merge_failed: str = ""  # why the map merge failed ("map merge failed: ..."), or ""


def batch_state(
    inputs: Mapping[int, DroneInputs],
    *,
    fusion_config: FusionConfig,
    mapping_config: MappingConfig,
    config: WorldBuildConfig,
    run_merge: MergeRunner = _direct,
) -> BatchState:
    """Steps 1-5 of the module docstring over the whole set of inputs; `run_merge(fn,
    *args)` calls the merge (directly, or in another process)."""
    notes: list[str] = []
    # 1. frames from GPS
    gps = {
        s: g for s in sorted(inputs)
        if (g := gps_frame(inputs[s].gps_offsets_m, config.gps_min_samples,
                           config.gps_frame_min_sigma_m)) is not None
    }
    # 2-4. merge, fuse; then take the landmark evidence of the most significantly faulty
    # drone out of the map and do it again, one drone at a time. One at a time because a
    # liar's tags in the merge bend the GPS-denied drones' frames, and against those frames
    # an honest drone looks faulty too: excluding every drone quarantined in the first pass
    # can take the honest GPS drone (the frames' only anchor) out with the liar.
    exclude: frozenset[int] = frozenset()
    for _ in range(len(inputs) + 1):
        merge, why = _merge(inputs, gps, mapping_config, config, exclude, run_merge)
        frames = _frames(inputs, gps, merge, config)
        ledger, invalid = _fuse_tags(inputs, frames, fusion_config, config)
        trust = ledger.trust()
        faulty = quarantined_drones(ledger)
        new = faulty - exclude
        if not config.exclude_faulty_from_map or not new:
            break
        worst = min(new, key=lambda s: (min(trust[s].log10_p), s))  # most significant first
        exclude = exclude | {worst}
    if why:
        notes.append(why)
    notes += _frame_notes(inputs, gps, frames, merge)
    # 5. targets
    targets = _targets(inputs, frames, fusion_config, config, faulty)
    return BatchState(merge, frames, ledger, invalid, faulty, exclude, targets, tuple(notes),
                      why if why.startswith(MERGE_FAILED) else "")


def assemble(
    inputs: Mapping[int, DroneInputs],
    *,
    origin: GeoOrigin,
    version: int,
    frames: Mapping[int, DroneFrame],
    ledger: Ledger,
    targets: Mapping[int, TargetEstimate],
    merge: MergeResult | None,
    exclude: frozenset[int],
    invalid: Mapping[int, int],
    notes: tuple[str, ...],
) -> WorldBuild:
    """The WorldModel (and its evidence) of fused beliefs, frames and targets."""
    trust = ledger.trust()
    faulty = quarantined_drones(ledger)
    landmarks: dict[int, LandmarkEstimate] = {}
    rejected_total = 0
    for key, b in sorted(ledger.beliefs().items(), key=lambda kv: repr(kv[0])):
        if not (isinstance(key, tuple) and key[0] == "tag"):
            continue
        tag_id = int(key[1])
        excluded = b.n_rejected + b.n_quarantined  # neither is counted in the estimate
        rejected_total += excluded
        other = b.conflict.clusters[1].sources if b.conflict is not None else ()
        landmarks[tag_id] = LandmarkEstimate(
            tag_id, b.mean, b.cov, b.n_accepted, excluded, str(b.rule), b.conflict is not None,
            tuple(int(s) for s in other if isinstance(s, int)), b.n_equivocated,
            tuple(int(s) for s in b.quarantined_sources if isinstance(s, int)),
        )
    drones: dict[int, DroneEstimate] = {}
    accepted: dict[int, int] = {}
    rejected: dict[int, int] = {}
    t_max = 0
    for sysid in sorted(inputs):
        d = inputs[sysid]
        t_max = max(t_max, d.last_time_us)
        fr = frames.get(sysid)
        known = fr is not None
        T = fr.at(d.last_time_us) if fr is not None else np.eye(4)
        pos = T[:3, :3] @ d.last_position_local_m + T[:3, 3]
        yaw = d.last_yaw_rad + float(np.arctan2(T[1, 0], T[0, 0]))
        tr = trust.get(sysid)
        accepted[sysid] = tr.accepted if tr else 0
        rejected[sysid] = tr.rejected if tr else 0
        st = d.status
        drones[sysid] = DroneEstimate(
            sysid=sysid, time_us=d.last_time_us, position_m=pos, yaw_rad=yaw, world_from_local=T,
            frame_known=known, battery_pct=st.battery_pct, mode=st.mode, armed=st.armed,
            link_ok=st.link_ok, faulty=sysid in faulty,
            fault_evidence=tr.evidence if tr and sysid in faulty else "",
            security=st.security,
            trust_log10_p=tr.log10_p if tr else (0.0, 0.0, 0.0, 0.0),
            equivocated=tr.equivocated if tr else 0, minority_keys=tr.minority_keys if tr else 0,
            trust_evidence=tr.evidence if tr else "",
            consistency_dof=tr.consistency_dof if tr else 0,
            # a GPS frame (one transform, no keyframe corrections) has no merge reason
            frame_reason="" if merge is None or (fr is not None and fr.kf_times_us is None)
            else merge.frame_reasons.get(sysid, ""),
        )
    world = WorldModel(
        version=version, time_us=t_max, origin=origin, landmarks=landmarks, targets=targets,
        drones=drones, rejected_observations=rejected_total, notes=notes,
    )
    return WorldBuild(
        world=world,
        world_from_local={s: f.at(inputs[s].last_time_us) for s, f in frames.items()
                          if s in inputs},
        frames=dict(frames), merge=merge, excluded_from_map=tuple(sorted(exclude)),
        accepted=accepted, rejected=rejected, invalid=dict(invalid), notes=notes,
    )


def build_world(
    inputs: Mapping[int, DroneInputs],
    *,
    origin: GeoOrigin,
    fusion_config: FusionConfig,
    mapping_config: MappingConfig,
    config: WorldBuildConfig,
    version: int,
    run_merge: MergeRunner = _direct,
) -> WorldBuild:
    """The world model for `inputs` (see the module docstring for the steps); run_merge
    as for batch_state."""
    st = batch_state(inputs, fusion_config=fusion_config, mapping_config=mapping_config,
                     config=config, run_merge=run_merge)
    return assemble(inputs, origin=origin, version=version, frames=st.frames, ledger=st.ledger,
                    targets=st.targets.estimates(), merge=st.merge, exclude=st.exclude,
                    invalid=st.invalid, notes=st.notes)
