"""A small synthetic swarm for world-build tests: per-drone adapter event streams.

Three drones fly back and forth (40 m, 50 s period) over a field with six tags on the
ground and one target driving east: drone 1 has GPS (GlobalPositionEvent beside every
pose), drones 2 and 3 are GPS-denied with local frames rotated by 20 and -35 degrees.
Every drone sees the tags within 15 m (Gaussian noise, seeded) and drone 1 sees the
target. Receipt times (rx_time_us) are 10 Hz from T0 with a per-drone phase, so streams
interleave. `drones(n)` repeats the pattern for bigger fleets (benchmarks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.events import Event, GlobalPositionEvent, Observation, PoseEvent

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
TAGS_M = np.array([[10.0, 10.0, 0.0], [25.0, 12.0, 0.0], [40.0, 8.0, 0.0],
                   [12.0, 18.0, 0.0], [27.0, 20.0, 0.0], [38.0, 17.0, 0.0]])
T0_US = 5_000_000
PERIOD_US = 100_000


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SynthDrone:
    sysid: int
    home_m: np.ndarray  # (3,) world NED
    yaw0_rad: float  # local frame's rotation (0 for GPS drones)
    gps: bool


DRONES = (SynthDrone(1, np.array([0.0, 10.0, 0.0]), 0.0, True),
          SynthDrone(2, np.array([0.0, 14.0, 0.0]), math.radians(20), False),
          SynthDrone(3, np.array([0.0, 18.0, 0.0]), math.radians(-35), False))


def target_m(t_s: float) -> np.ndarray:
    return np.array([5.0 + 1.5 * t_s, 15.0, 0.0])


def drone_events(d: SynthDrone, n_ticks: int, seed: int) -> list[Event]:
    """One drone's events in its adapter's order (poses at 10 Hz, tags every 3rd tick)."""
    rng = np.random.default_rng(seed * 100 + d.sysid)
    R = _rot(d.yaw0_rad)  # world_from_local rotation
    out: list[Event] = []
    seq = 0
    for k in range(n_ticks):
        t_us = k * PERIOD_US
        rx_us = T0_US + t_us + 7_000 * d.sysid
        t_s = t_us / 1e6
        world = d.home_m + np.array([20.0 - 20.0 * math.cos(0.125 * t_s),
                                      6.0 * math.sin(0.3 * t_s), -20.0])
        local = R.T @ (world - d.home_m) + rng.normal(0, 0.01, 3)
        yaw = 0.3 * math.sin(0.1 * t_s)
        out.append(PoseEvent(d.sysid, t_us, rx_us, local, np.zeros(3), yaw - d.yaw0_rad))
        if d.gps:
            lat, lon, alt = ORIGIN.to_geodetic(world + rng.normal(0, 0.05, 3))
            out.append(GlobalPositionEvent(d.sysid, t_us, rx_us, lat, lon, alt, 20.0,
                                           np.zeros(3), 0.0))
        if k % 3:
            continue
        seen = [(j, p) for j, p in enumerate(TAGS_M) if np.linalg.norm((p - world)[:2]) < 15]
        if d.sysid == 1 and np.linalg.norm((target_m(t_s) - world)[:2]) < 20:
            seen.append((-1, target_m(t_s)))
        for j, p in seen:
            pos_local = R.T @ (p - d.home_m) + rng.normal(0, 0.05, 3)
            kind = "target" if j < 0 else "tag"
            out.append(Observation(d.sysid, seq, t_us, kind, 0 if j < 0 else j, pos_local,
                                   np.eye(3) * 0.05**2, local, yaw))
            seq += 1
    return out


def drones(n: int) -> tuple[SynthDrone, ...]:
    """DRONES for n <= 3; beyond, more of the same pattern, homes staggered north."""
    if n <= len(DRONES):
        return DRONES[:n]
    out = list(DRONES)
    for i in range(len(DRONES) + 1, n + 1):
        base = DRONES[(i - 1) % 3]
        out.append(SynthDrone(i, base.home_m + np.array([-2.0 * ((i - 1) // 3), 0.0, 0.0]),
                              base.yaw0_rad, base.gps))
    return tuple(out)


def fleet_events(n_ticks: int, seed: int = 0, n_drones: int = 3) -> dict[int, list[Event]]:
    return {d.sysid: drone_events(d, n_ticks, seed) for d in drones(n_drones)}


def epoch_merge_args(n_drones: int, ticks: int, seed: int = 0) -> tuple:  # type: ignore[type-arg]
    """The arguments `build.merge_submaps` gets for the epoch merge of the synthetic swarm
    after `ticks` ticks of flight (submaps, GPS frame priors, mapping config), captured
    from the world build itself (used by the merge tests and bench/stream_merge.py)."""
    from droneswarm.mapping import MappingConfig
    from droneswarm.world.build import BuildSettings, _merge, gps_frame
    from droneswarm.world.records import DroneRecord

    build = BuildSettings()
    records = {s: DroneRecord(s, MappingConfig(), ORIGIN) for s in range(1, n_drones + 1)}
    for s, evs in fleet_events(ticks, seed, n_drones).items():
        for ev in evs:
            records[s].on_event(ev)
    inputs = {s: r.inputs() for s, r in sorted(records.items())}
    cfg = build.world
    gps = {s: g for s in sorted(inputs) if (g := gps_frame(inputs[s].gps_offsets_m,
                                                           cfg.gps_min_samples,
                                                           cfg.gps_frame_min_sigma_m))
           is not None}
    got: list[tuple] = []  # type: ignore[type-arg]
    _merge(inputs, gps, build.mapping, cfg, frozenset(),
           lambda _fn, *a: got.append(a) or (None, ""))  # type: ignore[func-returns-value]
    return got[0]
