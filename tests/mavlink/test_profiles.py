"""Autopilot profiles: chosen from HEARTBEAT (autopilot, type); modes, take-off, RTL/land."""

from __future__ import annotations

import math

import pytest

from droneswarm.mavlink import enums as E
from droneswarm.mavlink import modes
from droneswarm.mavlink.profiles import profile_for

AP, PX4 = E.MAV_AUTOPILOT_ARDUPILOTMEGA, E.MAV_AUTOPILOT_PX4


@pytest.mark.parametrize(
    ("autopilot", "vtype", "name"),
    [
        (AP, E.MAV_TYPE_QUADROTOR, "ArduCopter"),
        (AP, E.MAV_TYPE_HEXAROTOR, "ArduCopter"),
        (AP, E.MAV_TYPE_HELICOPTER, "ArduCopter"),
        (AP, E.MAV_TYPE_FIXED_WING, "ArduPlane"),
        (AP, 20, "ArduPlane"),  # MAV_TYPE_VTOL_QUADROTOR (a QuadPlane)
        (AP, E.MAV_TYPE_GROUND_ROVER, "Rover"),
        (AP, E.MAV_TYPE_SURFACE_BOAT, "Rover"),
        (AP, E.MAV_TYPE_SUBMARINE, "ArduSub"),
        (PX4, E.MAV_TYPE_QUADROTOR, "PX4"),
        (E.MAV_AUTOPILOT_GENERIC, E.MAV_TYPE_QUADROTOR, "generic"),
    ],
)
def test_profile_from_heartbeat(autopilot: int, vtype: int, name: str) -> None:
    p = profile_for(autopilot, vtype)
    assert p.name == name
    assert p.home_in_mission_seq0 == (autopilot == AP)
    assert p.sends_ekf_status == (autopilot == AP)


@pytest.mark.parametrize(
    ("vtype", "mode", "number"),
    [
        (E.MAV_TYPE_QUADROTOR, "GUIDED", 4), (E.MAV_TYPE_QUADROTOR, "AUTO", 3),
        (E.MAV_TYPE_QUADROTOR, "RTL", 6), (E.MAV_TYPE_QUADROTOR, "LAND", 9),
        (E.MAV_TYPE_QUADROTOR, "LOITER", 5), (E.MAV_TYPE_QUADROTOR, "SMART_RTL", 21),
        (E.MAV_TYPE_FIXED_WING, "GUIDED", 15), (E.MAV_TYPE_FIXED_WING, "AUTO", 10),
        (E.MAV_TYPE_FIXED_WING, "RTL", 11), (E.MAV_TYPE_FIXED_WING, "TAKEOFF", 13),
        (E.MAV_TYPE_FIXED_WING, "QLAND", 20),
        (E.MAV_TYPE_GROUND_ROVER, "HOLD", 4), (E.MAV_TYPE_GROUND_ROVER, "AUTO", 10),
        (E.MAV_TYPE_GROUND_ROVER, "GUIDED", 15), (E.MAV_TYPE_GROUND_ROVER, "RTL", 11),
    ],
)  # fmt: skip
def test_ardupilot_mode_numbers(vtype: int, mode: str, number: int) -> None:
    p = profile_for(AP, vtype)
    assert p.encode_mode(mode) == (1, number)
    assert p.decode_mode(1, number) == mode
    assert p.set_mode_params(mode) == (1.0, float(number))  # DO_SET_MODE: number in param2


def test_same_number_different_firmware() -> None:
    """Mode 10 is AUTO on ArduPlane and Rover but unknown on ArduCopter."""
    assert profile_for(AP, E.MAV_TYPE_FIXED_WING).decode_mode(1, 10) == "AUTO"
    assert profile_for(AP, E.MAV_TYPE_QUADROTOR).decode_mode(1, 10) == "CUSTOM(10)"
    assert profile_for(AP, E.MAV_TYPE_QUADROTOR).decode_mode(1, 4) == "GUIDED"
    assert profile_for(AP, E.MAV_TYPE_GROUND_ROVER).decode_mode(1, 4) == "HOLD"


def test_px4_modes_in_main_and_sub() -> None:
    p = profile_for(PX4, E.MAV_TYPE_QUADROTOR)
    base, custom = p.encode_mode("AUTO")
    assert custom == (modes.PX4_MAIN_AUTO << 16) | (modes.PX4_SUB_AUTO_MISSION << 24)
    assert p.set_mode_params("RTL") == (1.0, 4.0, 5.0)  # main AUTO, sub RTL
    assert p.set_mode_params("POSCTL") == (1.0, 3.0, 0.0)
    assert p.decode_mode(base, custom) == "AUTO"
    with pytest.raises(modes.UnknownModeError, match="PX4 has no mode 'QLAND'"):
        p.encode_mode("QLAND")
    with pytest.raises(modes.UnknownModeError, match="ArduCopter has no mode 'HOLD'"):
        profile_for(AP, E.MAV_TYPE_QUADROTOR).encode_mode("HOLD")


def test_takeoff_conventions() -> None:
    copter = profile_for(AP, E.MAV_TYPE_QUADROTOR)
    assert copter.takeoff_mode == "GUIDED" and copter.takeoff_by_command
    p = copter.takeoff_params(10.0, None)  # relative to home: home not needed
    assert p[6] == 10.0 and math.isnan(p[3])
    px4 = profile_for(PX4, E.MAV_TYPE_QUADROTOR)
    assert px4.takeoff_mode is None  # any mode
    assert px4.takeoff_params(10.0, 488.0)[6] == 498.0  # AMSL
    with pytest.raises(ValueError, match="AMSL"):
        px4.takeoff_params(10.0, None)
    plane = profile_for(AP, E.MAV_TYPE_FIXED_WING)
    assert plane.takeoff_mode == "TAKEOFF" and not plane.takeoff_by_command
    assert not profile_for(AP, E.MAV_TYPE_GROUND_ROVER).can_take_off
    assert not profile_for(PX4, E.MAV_TYPE_GROUND_ROVER).can_take_off


def test_rtl_land_hold_and_streams() -> None:
    copter = profile_for(AP, E.MAV_TYPE_QUADROTOR)
    assert (copter.rtl_mode, copter.land_mode, copter.hold_mode) == ("RTL", "LAND", "GUIDED")
    assert {"EKF_STATUS_REPORT", "HOME_POSITION"} <= set(copter.extra_rates_hz)
    assert copter.data_stream_fallback
    px4 = profile_for(PX4, E.MAV_TYPE_QUADROTOR)
    assert (px4.rtl_mode, px4.land_mode) == (None, None)  # NAV_RETURN_TO_LAUNCH / NAV_LAND
    assert not px4.extra_rates_hz and not px4.data_stream_fallback
    assert profile_for(AP, E.MAV_TYPE_GROUND_ROVER).hold_mode == "HOLD"
    for p in (copter, px4, profile_for(AP, E.MAV_TYPE_FIXED_WING)):
        for name in ("GUIDED", "AUTO", "RTL"):
            assert name in p.mode_names  # every profile has the canonical modes
