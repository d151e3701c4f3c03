"""Mission read-back comparison as each firmware stores items (mission_compare.py).

The ArduPilot rules were measured against ArduCopter SITL (tests/ardupilot checks them
live); here a model of that storage is checked property-wise, and every tolerance is
attacked: a difference just beyond it must be caught."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.mavlink import enums as E
from droneswarm.mavlink.mission_compare import ALT_TOLERANCE_M, first_difference
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.profiles import profile_for

COPTER = profile_for(E.MAV_AUTOPILOT_ARDUPILOTMEGA, E.MAV_TYPE_QUADROTOR)
PX4 = profile_for(E.MAV_AUTOPILOT_PX4, E.MAV_TYPE_QUADROTOR)
POSITIONAL = (16, 19, 21, 22)


def ardupilot_stores(it: MissionItemInt) -> MissionItemInt:
    """What ArduCopter SITL returned for each kind of item (see mission_compare.py)."""
    frame = {5: 0, 6: 3, 11: 10}.get(it.frame, it.frame)
    z0 = lambda v: 0.0 if math.isnan(v) else v  # noqa: E731
    p = [z0(it.param1), z0(it.param2), z0(it.param3), z0(it.param4)]
    trunc = lambda v: float(math.trunc(v))  # noqa: E731
    if it.command == 16:
        p = [trunc(p[0]), 0.0, 0.0, 0.0]
    elif it.command == 19:
        p = [trunc(p[0]), 0.0, -1.0 if p[2] < 0 else 1.0, float(p[3] != 0)]
    elif it.command == 21:
        p = [trunc(p[0]), 0.0, 0.0, float(p[3] != 0)]
    elif it.command in (20, 22):
        p = [0.0, 0.0, 0.0, 0.0]
    elif it.command == 178:
        p[3] = 0.0
    if it.command in POSITIONAL:
        z = math.trunc(round(it.z * 100, 6)) / 100.0  # int32 centimetres, truncated
        x, y = it.x, it.y
    else:
        frame, x, y, z = 0, 0, 0, 0.0
    return dataclasses.replace(
        it, frame=frame, param1=p[0], param2=p[1], param3=p[2], param4=p[3], x=x, y=y, z=z
    )


def _as_planned(it: MissionItemInt) -> MissionItemInt:
    """Items without a position go out as planners write them: frame 2, x = y = z = 0."""
    if it.command in POSITIONAL:
        return it
    return dataclasses.replace(it, frame=2, x=0, y=0, z=0.0)


_item = st.builds(
    MissionItemInt,
    seq=st.just(0),
    frame=st.sampled_from([0, 3, 6]),
    command=st.sampled_from([16, 19, 20, 21, 22, 178]),
    param1=st.floats(0, 3600, allow_nan=False),
    param2=st.floats(0, 100, allow_nan=False),
    param3=st.floats(-100, 100, allow_nan=False),
    param4=st.one_of(st.just(math.nan), st.floats(-180, 180)),
    x=st.integers(-900_000_000, 900_000_000).filter(bool),
    y=st.integers(-1_800_000_000, 1_800_000_000).filter(bool),
    z=st.floats(-100, 5000, allow_nan=False),
).map(_as_planned)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(_item)
def test_what_ardupilot_stores_passes(it: MissionItemInt) -> None:
    assert first_difference(it, ardupilot_stores(it), COPTER) is None


@settings(max_examples=100, deadline=None, derandomize=True)
@given(_item, st.sampled_from(["x", "y", "z", "command", "frame", "autocontinue"]))
def test_a_real_change_is_caught(it: MissionItemInt, field: str) -> None:
    stored = ardupilot_stores(it)
    if field in ("x", "y", "z") and it.command not in POSITIONAL:
        return  # not stored for these commands
    bumped = {
        "x": stored.x + 1, "y": stored.y - 1, "z": stored.z + 2 * ALT_TOLERANCE_M,
        "command": 17 if it.command != 17 else 18, "frame": 10,
        "autocontinue": 1 - stored.autocontinue,
    }[field]  # fmt: skip
    got = dataclasses.replace(stored, **{field: bumped})
    assert first_difference(it, got, COPTER) is not None


def test_named_fields_and_tolerances() -> None:
    wp = MissionItemInt(0, 6, 16, param1=2.5, param2=2.0, param4=math.nan, x=1, y=2, z=12.345)
    got = ardupilot_stores(wp)
    assert (got.frame, got.param1, got.param2, got.z) == (3, 2.0, 0.0, 12.34)
    assert first_difference(wp, got, COPTER) is None
    assert "param1" in (first_difference(wp, dataclasses.replace(got, param1=3.0), COPTER) or "")
    assert "z" in (first_difference(wp, dataclasses.replace(got, z=12.32), COPTER) or "")
    speed = MissionItemInt(0, 2, 178, param1=1, param2=4.5, param3=-1)
    assert first_difference(speed, ardupilot_stores(speed), COPTER) is None
    bad = dataclasses.replace(ardupilot_stores(speed), param2=4.6)
    assert "param2" in (first_difference(speed, bad, COPTER) or "")  # speeds are floats


def test_px4_keeps_what_it_is_sent() -> None:
    wp = MissionItemInt(0, 6, 16, param1=2.5, param2=2.0, x=1, y=2, z=12.345)
    assert first_difference(wp, wp, PX4) is None
    assert first_difference(wp, ardupilot_stores(wp), PX4) is not None  # PX4 must not drop


@pytest.mark.parametrize("frame", [5, 6, 11])
def test_int_frames_read_back_without_suffix(frame: int) -> None:
    wp = MissionItemInt(0, frame, 16, x=1, y=2, z=10.0)
    plain = {5: 0, 6: 3, 11: 10}[frame]
    assert first_difference(wp, dataclasses.replace(wp, frame=plain), COPTER) is None
    assert first_difference(wp, dataclasses.replace(wp, frame=1), COPTER) is not None


def test_other_commands_by_storage_class() -> None:
    """Commands without a measured rule: each param may come back float, truncated, 0,
    a sign or a flag; anything else is a difference. Location fields count only where a
    position was sent (DO_MOUNT_CONTROL keeps its mode in z)."""
    servo = MissionItemInt(0, 2, 183, param1=3.4, param2=1500.0)  # DO_SET_SERVO
    assert first_difference(servo, dataclasses.replace(servo, frame=0, param1=3.0), COPTER) is None
    moved = dataclasses.replace(servo, frame=0, param2=1400.0)
    assert "param2" in (first_difference(servo, moved, COPTER) or "")
    mount = MissionItemInt(0, 2, 205, param1=1.7)
    assert first_difference(mount, dataclasses.replace(mount, frame=0, z=2.0), COPTER) is None
    roi = MissionItemInt(0, 6, 201, x=100, y=200, z=30.0)  # DO_SET_ROI: a position
    assert first_difference(roi, dataclasses.replace(roi, frame=3), COPTER) is None
    assert first_difference(roi, dataclasses.replace(roi, frame=3, y=201), COPTER) == "x / y"
