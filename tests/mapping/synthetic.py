"""A small seeded synthetic world: GPS-denied drones with drifting odometry over tags.

Each drone starts at its own place with an unknown yaw (its local NED frame), flies a
loop at 10 m altitude while its odometry drifts in yaw and scale, and sees ground tags
within `view_m`. `make_world` feeds LocalMaps exactly as the supervisor would (odometry at
10 Hz, observations in the drone's local frame) and keeps the ground truth.
Until sitl's scenario is wired in, tests and the demo numbers use this world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from droneswarm.mapping import LocalMap, MappingConfig
from droneswarm.mapping.geometry import inverse, yaw_pose


@dataclass
class DroneTruth:
    world_from_local: np.ndarray  # (4, 4) true frame of the drone's odometry origin
    times_us: list[int] = field(default_factory=list)
    poses_world: list[np.ndarray] = field(default_factory=list)  # true (4, 4)
    poses_odom: list[np.ndarray] = field(default_factory=list)  # drifted, local frame


@dataclass
class World:
    tags_world: dict[int, np.ndarray]
    drones: dict[int, DroneTruth]
    maps: dict[int, LocalMap]

    def true_pose_at(self, drone: int, time_us: int) -> np.ndarray:
        d = self.drones[drone]
        i = int(np.argmin(np.abs(np.asarray(d.times_us) - time_us)))
        return d.poses_world[i]


def make_world(seed: int = 0, n_drones: int = 4, n_tags: int = 12, duration_s: float = 60.0,
               config: MappingConfig | None = None, view_m: float = 14.0,
               yaw_drift_rad_per_s: float = 0.002, sigma_obs_m: float = 0.15,
               wrong_tags_drone: int | None = None) -> World:
    """Seeded world; drone ids 1..n_drones. wrong_tags_drone: that drone mislabels tags."""
    rng = np.random.default_rng(seed)
    cfg = config or MappingConfig()
    tags = {int(t): np.array([*rng.uniform(-25, 25, 2), 0.0]) for t in range(n_tags)}
    drones: dict[int, DroneTruth] = {}
    maps: dict[int, LocalMap] = {}
    relabel = {t: int(v) for t, v in zip(tags, rng.permutation(list(tags)), strict=True)}
    for d in range(1, n_drones + 1):
        start = np.array([*rng.uniform(-20, 20, 2), -10.0])
        yaw0 = rng.uniform(-math.pi, math.pi)
        wfl = yaw_pose(start, yaw0)
        truth = DroneTruth(wfl)
        lm = LocalMap(d, cfg)
        center = rng.uniform(-8, 8, 2)
        radius = rng.uniform(12, 20)
        phase = math.atan2(start[1] - center[1], start[0] - center[0])
        speed = 3.0
        drift_yaw = 0.0
        scale = 1.0 + rng.normal(0, 0.01)
        odom = np.eye(4)
        prev_true = None
        for i in range(int(duration_s * 10) + 1):
            t_us = i * 100_000
            ang = phase + speed * (i * 0.1) / radius
            # spiral in from the start point to the loop
            w = min(1.0, i / 100.0)
            loop = np.array([center[0] + radius * math.cos(ang),
                             center[1] + radius * math.sin(ang), -10.0])
            pos = (1 - w) * start + w * loop
            heading = ang + math.pi / 2
            true = yaw_pose(pos, heading)
            if prev_true is None:
                odom = inverse(wfl) @ true
            else:
                rel = inverse(prev_true) @ true
                drift_yaw += rng.normal(yaw_drift_rad_per_s * 0.1, 0.0005)
                noisy = rel.copy()
                noisy[:3, 3] = rel[:3, 3] * scale + rng.normal(0, 0.005, 3) * [1, 1, 0.2]
                noisy = noisy @ yaw_pose(np.zeros(3), rng.normal(0, 0.0005)
                                         + yaw_drift_rad_per_s * 0.1)
                odom = odom @ noisy
            prev_true = true
            truth.times_us.append(t_us)
            truth.poses_world.append(true)
            truth.poses_odom.append(odom.copy())
            lm.add_odometry(t_us, odom[:3, 3], math.atan2(odom[1, 0], odom[0, 0]))
            if i % 5:
                continue
            for tag, tw in tags.items():
                rel_t = inverse(true) @ np.r_[tw, 1.0]
                rng_m = float(np.linalg.norm(rel_t[:3]))
                if np.linalg.norm(rel_t[:2]) > view_m:
                    continue
                sig = sigma_obs_m + 0.01 * rng_m
                meas_body = rel_t[:3] + rng.normal(0, sig, 3)
                p_local = odom[:3, :3] @ meas_body + odom[:3, 3]
                tid = relabel[tag] if d == wrong_tags_drone else tag
                lm.add_observation(t_us, tid, p_local, np.eye(3) * sig**2)
        drones[d] = truth
        maps[d] = lm
    return World(tags, drones, maps)
