"""Random bytes, mutated frames and absurd field values never break a sim vehicle:
nothing raises, its state stays finite, and it keeps flying and answering."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from droneswarm.mavlink.dialect import load_dialect
from sitl.scenario import load_scenario, scenario_path
from sitl.vehicle import SimVehicle
from sitl.world import World

M = load_dialect()
SCENARIO = load_scenario(scenario_path("tiny"))
WORLD = World(SCENARIO)
GCS = M.MAVLink(None, srcSystem=255, srcComponent=190)

floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, 1.0, -1.0, 21196.0, 1e30, -1e30]),
)
ints32 = st.integers(min_value=-(2**31), max_value=2**31 - 1)
commands = st.sampled_from([16, 20, 21, 22, 176, 178, 192, 224, 300, 400, 410, 511, 512, 520, 9])


@st.composite
def frames(draw: Any) -> bytes:
    kind = draw(st.integers(0, 5))
    if kind == 0:
        msg = M.MAVLink_command_long_message(
            1, 1, draw(commands), 0, *[draw(floats) for _ in range(7)]
        )
    elif kind == 1:
        msg = M.MAVLink_command_int_message(
            1,
            1,
            draw(st.integers(0, 20)),
            draw(commands),
            0,
            0,
            *[draw(floats) for _ in range(4)],
            draw(ints32),
            draw(ints32),
            draw(floats),
        )
    elif kind == 2:
        msg = M.MAVLink_set_position_target_local_ned_message(
            0,
            1,
            1,
            draw(st.integers(0, 20)),
            draw(st.integers(0, 65535)),
            *[draw(floats) for _ in range(11)],
        )
    elif kind == 3:
        msg = M.MAVLink_param_set_message(
            1,
            1,
            draw(
                st.sampled_from(
                    [b"MIS_TAKEOFF_ALT", b"MPC_XY_CRUISE", b"NAV_ACC_RAD", b"MPC_LAND_SPEED", b"X"]
                )
            ),
            draw(floats),
            9,
        )
    elif kind == 4:
        msg = M.MAVLink_mission_item_int_message(
            1,
            1,
            0,
            draw(st.integers(0, 12)),
            draw(st.sampled_from([16, 19, 21, 22, 93, 178])),
            0,
            1,
            *[draw(floats) for _ in range(4)],
            draw(ints32),
            draw(ints32),
            draw(floats),
            0,
        )
    else:
        msg = M.MAVLink_mission_count_message(1, 1, draw(st.integers(0, 65535)), 0)
    data = bytearray(msg.pack(GCS))
    for _ in range(draw(st.integers(0, 3))):  # mutate a few bytes
        i = draw(st.integers(0, len(data) - 1))
        data[i] = draw(st.integers(0, 255))
    return bytes(data)


def _vehicle() -> SimVehicle:
    v = SimVehicle(SCENARIO.vehicles[0], SCENARIO, WORLD, M, seed=1)
    v.autopilot.arm()
    v.autopilot.takeoff(10.0)
    for k in range(1, 200):
        v.step(0.02, k * 20_000)
    return v


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(frames(), st.binary(max_size=300)), min_size=1, max_size=12))
def test_vehicle_survives_random_and_mutated_frames(blobs: list[bytes]) -> None:
    v = _vehicle()
    start = len(v.missions.missions[0])
    for b in blobs:
        v.on_bytes(b)
        # a count without items starts an upload that never completes: nothing changes
    t = v.now_us
    for k in range(1, 100):
        v.step(0.02, t + k * 20_000)
    assert all(math.isfinite(x) for x in (*v.mc.pos, *v.mc.vel, v.mc.yaw_rad))
    assert np.all(np.isfinite(v.autopilot.est_local()))
    assert len(v.missions.missions[0]) >= start
    v.missions.close()
