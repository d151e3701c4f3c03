from __future__ import annotations

import pytest

from droneswarm.mavlink import modes


@pytest.mark.parametrize("autopilot", [modes.MAV_AUTOPILOT_PX4, modes.MAV_AUTOPILOT_ARDUPILOTMEGA])
@pytest.mark.parametrize("name", ["GUIDED", "AUTO", "LAND", "RTL"])
def test_round_trip(autopilot: int, name: str) -> None:
    base, custom = modes.encode_mode(autopilot, name)
    assert modes.decode_mode(autopilot, base, custom) == name


def test_px4_mission_encoding() -> None:
    assert modes.encode_mode(modes.MAV_AUTOPILOT_PX4, "auto")[1] == (4 << 16) | (4 << 24)


def test_unknown_mode_named() -> None:
    with pytest.raises(modes.UnknownModeError, match="FLIP"):
        modes.encode_mode(modes.MAV_AUTOPILOT_PX4, "FLIP")
