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

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from droneswarm.dronestate import DroneInputs
from droneswarm.fusion import Contribution, FusionConfig, FusionError, Ledger, TargetTracker
from droneswarm.geo import GeoOrigin
from droneswarm.mapping import MapMerger, MappingConfig, MappingError, MergeResult
from droneswarm.world import DroneEstimate, LandmarkEstimate, TargetEstimate, WorldModel


@dataclass(frozen=True)
class WorldBuildConfig:
    """How observations become world contributions. Std values in metres."""

    gps_min_samples: int = 5  # GPS/odometry pairs before a drone's frame counts as known
    gps_frame_sigma_m: float = 0.5  # prior on a GPS drone's frame translation
    gps_frame_sigma_rad: float = 0.02  # and rotation (GPS local frames are north-aligned)
    frame_sigma_m: float = 0.05  # added to every observation for its frame's uncertainty
    obs_std_floor_m: float = 0.02  # no observation is trusted beyond this
    exclude_faulty_from_map: bool = True  # drop quarantined drones' tags from the merge


@dataclass(frozen=True)
class WorldBuild:
    """A world model and the evidence behind it."""

    world: WorldModel
    world_from_local: Mapping[int, np.ndarray]  # sysid -> (4, 4)
    merge: MergeResult | None
    excluded_from_map: tuple[int, ...] = ()
    accepted: Mapping[int, int] = field(default_factory=dict)  # per drone
    rejected: Mapping[int, int] = field(default_factory=dict)
    invalid: Mapping[int, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


def gps_frame(offsets_m: np.ndarray, min_samples: int) -> np.ndarray | None:
    """world_from_local (4, 4) of a GPS drone from (K, 3) offsets, or None if too few."""
    if offsets_m.shape[0] < min_samples:
        return None
    t = np.median(offsets_m, axis=0)
    T = np.eye(4)
    T[:3, 3] = t
    return T


def _transform(T: np.ndarray, p: np.ndarray, cov: np.ndarray, extra_var: float) -> tuple:
    R = T[:3, :3]
    return R @ p + T[:3, 3], R @ cov @ R.T + extra_var * np.eye(3)


def _merge(
    inputs: Mapping[int, DroneInputs],
    gps: Mapping[int, np.ndarray],
    mapping_config: MappingConfig,
    cfg: WorldBuildConfig,
    exclude: frozenset[int],
) -> tuple[MergeResult | None, str]:
    merger = MapMerger(mapping_config)
    added = 0
    for sysid in sorted(inputs):
        if sysid in exclude:
            continue
        if sysid in gps:
            merger.set_frame_prior(
                sysid, gps[sysid], cfg.gps_frame_sigma_m, cfg.gps_frame_sigma_rad
            )
        merger.add_submap(inputs[sysid].submap)
        added += 1
    if added == 0:
        return None, "no submaps to merge"
    try:
        return merger.optimize(incremental=False), ""
    except MappingError as exc:
        return None, f"map merge failed: {exc}"


def _frames(
    inputs: Mapping[int, DroneInputs], gps: Mapping[int, np.ndarray], merge: MergeResult | None
) -> dict[int, np.ndarray]:
    frames: dict[int, np.ndarray] = {}
    for sysid in sorted(inputs):
        if merge is not None and merge.frame_known.get(sysid, False):
            frames[sysid] = np.asarray(merge.world_from_local[sysid], dtype=float)
        elif sysid in gps:
            frames[sysid] = gps[sysid]
    return frames


def _fuse_tags(
    inputs: Mapping[int, DroneInputs],
    frames: Mapping[int, np.ndarray],
    fusion_config: FusionConfig,
    cfg: WorldBuildConfig,
) -> tuple[Ledger, dict[int, int]]:
    ledger = Ledger(fusion_config)
    invalid: dict[int, int] = {}
    extra = cfg.frame_sigma_m**2 + cfg.obs_std_floor_m**2
    for sysid in sorted(frames):
        T = frames[sysid]
        for obs in inputs[sysid].observations:
            if obs.kind != "tag":
                continue
            mean, cov = _transform(T, obs.position_local_m, obs.cov_m2, extra)
            try:
                c = Contribution.from_mean_cov(sysid, obs.seq, obs.time_us, ("tag", obs.object_id),
                                               mean, cov)
            except FusionError:
                invalid[sysid] = invalid.get(sysid, 0) + 1
                continue
            if ledger.add(c).status == "invalid":
                invalid[sysid] = invalid.get(sysid, 0) + 1
    return ledger, invalid


def _targets(
    inputs: Mapping[int, DroneInputs],
    frames: Mapping[int, np.ndarray],
    fusion_config: FusionConfig,
    cfg: WorldBuildConfig,
    faulty: frozenset[int],
) -> dict[int, TargetEstimate]:
    trackers: dict[int, TargetTracker] = {}
    latest: dict[int, int] = {}
    extra = cfg.frame_sigma_m**2 + cfg.obs_std_floor_m**2
    for sysid in sorted(frames):
        if sysid in faulty:
            continue
        T = frames[sysid]
        for obs in inputs[sysid].observations:
            if obs.kind != "target":
                continue
            mean, cov = _transform(T, obs.position_local_m, obs.cov_m2, extra)
            tr = trackers.setdefault(obs.object_id, TargetTracker(fusion_config))
            try:
                tr.add(Contribution.from_mean_cov(sysid, obs.seq, obs.time_us,
                                                  ("target", obs.object_id), mean, cov))
            except FusionError:
                continue
            latest[obs.object_id] = max(latest.get(obs.object_id, 0), obs.time_us)
    out: dict[int, TargetEstimate] = {}
    for tid in sorted(trackers):
        try:
            est = trackers[tid].estimate(latest[tid])
        except FusionError:
            continue
        out[tid] = TargetEstimate(tid, latest[tid], est.position_m, est.velocity_mps, est.cov,
                                  est.n_accepted)
    return out


def build_world(
    inputs: Mapping[int, DroneInputs],
    *,
    origin: GeoOrigin,
    fusion_config: FusionConfig,
    mapping_config: MappingConfig,
    config: WorldBuildConfig,
    version: int,
) -> WorldBuild:
    """The world model for `inputs` (see the module docstring for the steps)."""
    notes: list[str] = []
    # 1. frames from GPS
    gps = {
        s: T for s in sorted(inputs)
        if (T := gps_frame(inputs[s].gps_offsets_m, config.gps_min_samples)) is not None
    }
    # 2-4. merge, fuse; once more without the quarantined drones' landmark evidence
    exclude: frozenset[int] = frozenset()
    for _ in range(2):
        merge, why = _merge(inputs, gps, mapping_config, config, exclude)
        frames = _frames(inputs, gps, merge)
        ledger, invalid = _fuse_tags(inputs, frames, fusion_config, config)
        trust = ledger.trust()
        faulty = frozenset(s for s, t in trust.items() if t.faulty and isinstance(s, int))
        if not config.exclude_faulty_from_map or faulty <= exclude:
            break
        exclude = faulty
    if why:
        notes.append(why)
    # 5. targets
    targets = _targets(inputs, frames, fusion_config, config, faulty)
    landmarks: dict[int, LandmarkEstimate] = {}
    rejected_total = 0
    for key, b in sorted(ledger.beliefs().items(), key=lambda kv: repr(kv[0])):
        if not (isinstance(key, tuple) and key[0] == "tag"):
            continue
        tag_id = int(key[1])
        rejected_total += b.n_rejected
        landmarks[tag_id] = LandmarkEstimate(
            tag_id, b.mean, b.cov, b.n_accepted, b.n_rejected, str(b.rule), b.conflict is not None
        )
    drones: dict[int, DroneEstimate] = {}
    accepted: dict[int, int] = {}
    rejected: dict[int, int] = {}
    t_max = 0
    for sysid in sorted(inputs):
        d = inputs[sysid]
        t_max = max(t_max, d.last_time_us)
        T = frames.get(sysid)
        known = T is not None
        T = T if T is not None else np.eye(4)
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
        )
    world = WorldModel(
        version=version, time_us=t_max, origin=origin, landmarks=landmarks, targets=targets,
        drones=drones, rejected_observations=rejected_total, notes=tuple(notes),
    )
    return WorldBuild(
        world=world, world_from_local=frames, merge=merge, excluded_from_map=tuple(sorted(exclude)),
        accepted=accepted, rejected=rejected, invalid=invalid, notes=tuple(notes),
    )
