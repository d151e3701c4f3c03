"""ArduPilot conventions in telemetry and commands: no position before GPS lock,
mission progress in the uploaded list's numbering, arming from an unarmable mode."""

from __future__ import annotations

from typing import Any

import pytest
from mav_fake_vehicle import FakeVehicle

from droneswarm.mavlink import enums as E
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.mavlink.events import GlobalPositionEvent, MissionProgressEvent
from droneswarm.mavlink.health import LinkHealth
from droneswarm.mavlink.observe import ObservationBuilder, ObservationConfig
from droneswarm.mavlink.state import VehicleState
from droneswarm.mavlink.telemetry import Telemetry
from droneswarm.mavlink.transport import open_link

D = load_dialect()


def telemetry(autopilot: int) -> tuple[Telemetry, VehicleState, list[Any]]:
    s = VehicleState(1)
    s.autopilot, s.vehicle_type = autopilot, E.MAV_TYPE_QUADROTOR
    out: list[Any] = []
    obs = ObservationBuilder(1, ObservationConfig(), out.append)
    t = Telemetry(1, 1, s, out.append, obs, ObservationConfig(),
                  LinkHealth(3_000_000, lambda *a: None), lambda: 0)  # fmt: skip
    return t, s, out


def test_no_position_before_gps_lock_is_counted_not_emitted() -> None:
    t, s, out = telemetry(E.MAV_AUTOPILOT_ARDUPILOTMEGA)
    t.handlers[33](D.MAVLink_global_position_int_message(1000, 0, 0, 584000, 0, 0, 0, 0, 0), 1)
    assert out == [] and s.global_positions_no_fix == 1 and s.lat != s.lat  # still NaN
    t.handlers[33](
        D.MAVLink_global_position_int_message(2000, -353632610, 1491652300, 584000, 0, 0, 0, 0, 0),
        2,
    )
    (ev,) = out
    assert isinstance(ev, GlobalPositionEvent) and ev.lat_deg == pytest.approx(-35.363261)


@pytest.mark.parametrize(("autopilot", "offset"), [(E.MAV_AUTOPILOT_ARDUPILOTMEGA, 1),
                                                   (E.MAV_AUTOPILOT_PX4, 0)])  # fmt: skip
def test_mission_progress_in_uploaded_numbering(autopilot: int, offset: int) -> None:
    t, s, out = telemetry(autopilot)
    t.handlers[42](D.MAVLink_mission_current_message(3, 6), 1)  # seq 3 of 6 on the wire
    t.handlers[46](D.MAVLink_mission_item_reached_message(3), 2)
    cur, reached = out
    assert isinstance(cur, MissionProgressEvent) and isinstance(reached, MissionProgressEvent)
    assert (cur.current_seq, cur.total) == (3 - offset, 6 - offset)
    assert reached.reached_seq == 3 - offset and s.mission_reached == 3 - offset


async def test_arm_from_rtl_goes_through_guided() -> None:
    ap = E.MAV_AUTOPILOT_ARDUPILOTMEGA
    cfg = AdapterConfig(heartbeat_timeout_s=2.0, request_streams=False)
    async with FakeVehicle([1], autopilot=ap) as fv, open_link(fv.url, gcs_heartbeat_hz=20) as link:
        async with DroneAdapter(link, 1, config=cfg) as drone:
            await drone.set_mode("RTL")
            await drone.wait_for(lambda st: st.mode == "RTL", timeout_s=3.0)
            await drone.arm()
            seen = [(c.command, c.param1, c.param2) for c in fv.vehicles[1].commands_seen]
            assert seen[-2:] == [(176, 1.0, 4.0), (400, 1.0, 0.0)]  # GUIDED, then arm
            await drone.wait_for(lambda st: st.mode == "GUIDED", timeout_s=3.0)
            await drone.arm()  # armable already: no mode change
            assert fv.vehicles[1].commands_seen[-1].command == 400
            assert fv.vehicles[1].commands_seen[-2].command == 400


def test_mission_over_is_the_last_item_not_one_past() -> None:
    """ArduCopter reports MISSION_CURRENT seq = count once the mission is over."""
    t, s, out = telemetry(E.MAV_AUTOPILOT_ARDUPILOTMEGA)
    t.handlers[42](D.MAVLink_mission_current_message(7, 7), 1)  # home + 6 items, over
    assert (s.mission_seq, s.mission_total) == (5, 6)
