"""Helpers for the droneswarm.logs tests: synthetic MAVLink streams, world models, a full log."""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.logs.recorder import FlightRecorder
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.mavlink.events import Observation
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.raw import RawFrame
from droneswarm.world import DroneEstimate, LandmarkEstimate, TargetEstimate, WorldModel

D = load_dialect()
T0_US = 1_765_000_000_000_000
ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)


def flight_frames(n_drones: int, rate_hz: float, seconds: float, seed: int = 1,
                  link: str = "udpin://127.0.0.1:14550") -> list[RawFrame]:
    """A synthetic fleet's rx stream: per drone HEARTBEAT, GLOBAL_POSITION_INT,
    LOCAL_POSITION_NED, ATTITUDE, in time order, one datagram (frame) each."""
    rng = random.Random(seed)
    packers = {s: D.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, n_drones + 1)}
    out = []
    n = int(rate_hz * seconds)
    for i in range(n):
        for s, mav in packers.items():
            t_ms = int(i * 1000 / rate_hz)
            kind = i % 4
            if kind == 0:
                msg = D.MAVLink_heartbeat_message(2, 12, 89, 0, 4, 3)
            elif kind == 1:
                msg = D.MAVLink_global_position_int_message(
                    t_ms, 473977420 + 10 * i + s, 85455940 + 7 * i, 538000, 50000,
                    rng.randint(-300, 300), 0, 0, 9000)
            elif kind == 2:
                msg = D.MAVLink_local_position_ned_message(
                    t_ms, 0.1 * i, 0.05 * i * s, -50.0, 1.0, 0.5, 0.0)
            else:
                msg = D.MAVLink_attitude_message(t_ms, 0.01, 0.02, math.sin(i / 100), 0, 0, 0)
            t_us = T0_US + int(i * 1e6 / rate_hz) + 97 * s  # distinct, exact microseconds
            out.append(RawFrame(t_us, link, "rx", msg.pack(mav)))
    out.sort(key=lambda f: f.time_us)
    return out


def sample_world(version: int = 1, time_us: int = T0_US) -> WorldModel:
    lm = {t: LandmarkEstimate(t, np.array([10.0 * t, -3.3 * t, 0.1 / 3]),
                              np.diag([0.01 * t, 0.02, 0.04]) + 1e-3, 5 + t, t % 2,
                              "information-sum", conflict=(t == 3),
                              conflict_sources=(4, 5) if t == 3 else (), n_equivocated=t - 1,
                              quarantined_sources=(2,) if t == 2 else ())
          for t in (1, 2, 3)}
    tg = {7: TargetEstimate(7, time_us, np.array([1.5, 2.5, 0.0]), np.array([0.3, -0.1, 0.0]),
                            np.eye(6) * 0.7, 12, n_rejected=3, n_equivocated=1)}
    w2l = np.eye(4)
    w2l[:3, 3] = [5.0, -2.0, 0.0]
    dr = {1: DroneEstimate(1, time_us, np.array([1.0, 2.0, -30.0]), 0.25, w2l, True, 87.5,
                           "AUTO", True, True),
          2: DroneEstimate(2, time_us, np.array([-1.0, 2.0, -31.0]), -1.0, np.eye(4), False,
                           float("nan"), "GUIDED", True, False, faulty=True,
                           fault_evidence="chi2 4/5 rejected",
                           trust_log10_p=(-12.5, -3.25, 0.0, float("-inf")), equivocated=2,
                           minority_keys=1, trust_evidence="4 of 5 tested rejected")}
    return WorldModel(version, time_us, ORIGIN, lm, tg, dr, rejected_observations=4,
                      notes=("test",))


def write_full_log(path: Path, frames: list[RawFrame] | None = None,
                   chunk_size: int = 128 * 1024) -> dict[str, int]:
    """A log using every recorder method. Returns messages written per topic."""
    frames = flight_frames(2, 20.0, 2.0) if frames is None else frames
    counts: dict[str, int] = {}
    with FlightRecorder(path, config={"fusion": {"gate": 0.99}, "n": 2},
                        scenario={"name": "unit", "drones": 2}, chunk_size=chunk_size) as rec:
        for f in frames:
            rec.tap(f)
        counts["raw"] = len(frames)
        tx = RawFrame(T0_US + 5, "udpin://127.0.0.1:14550", "tx",
                      D.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(D.MAVLink(None)))
        rec.tap(tx)
        for k in range(3):
            t = T0_US + k * 500_000
            rec.write_location_fix(1, t, 47.39 + k * 1e-5, 8.54, 500.0, np.diag([1.0, 2.0, 4.0]))
            rec.write_pose(1, t, np.array([k * 1.0, 0.5, -30.0]), 0.1 * k)
            rec.write_frame_transform(1, t, np.eye(4))
            rec.write_detection(t, Observation(1, k, t, "tag", 3, np.array([1.0, 2.0, 0.0]),
                                               np.eye(3) * 0.04, np.zeros(3), 0.1))
            rec.write_world(sample_world(k + 1, t))
            rec.write_log(t, "warning", "fusion", f"outlier rejected {k}")
        rec.write_pose_graph(T0_US, np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.0]]),
                             np.array([[0, 1], [1, 2]]), np.array([[2, 0]]))
        rec.write_mission(1, T0_US, [
            MissionItemInt(0, 0, 16, x=473977420, y=85455940, z=0.0),
            MissionItemInt(1, 3, 16, x=473987420, y=85465940, z=30.0, param4=float("nan")),
        ])
        rec.write_json("/custom/thing", T0_US, {"a": [1, 2, 3]})
    return counts
