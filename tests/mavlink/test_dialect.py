"""The generated dialect packs TARGET_RELATIVE as upstream defines it and parses it back."""

from __future__ import annotations

import pytest

from droneswarm.mavlink.dialect import load_dialect


def test_target_relative_round_trip() -> None:
    m = load_dialect()
    mav = m.MAVLink(None, srcSystem=3, srcComponent=1)
    msg = m.MAVLink_target_relative_message(
        123456,
        7,
        m.TARGET_OBS_FRAME_BODY_FRD,
        1.5,
        -2.0,
        30.0,
        [0.1, 0.1, 0.3],
        0.05,
        [1, 0, 0, 0],
        [1, 0, 0, 0],
        m.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
    )
    frame = msg.pack(mav)
    assert len(frame) == 83  # 10 header + 71 payload + 2 CRC (MAVLink 2)
    rx = m.MAVLink(None)
    (out,) = rx.parse_buffer(frame)
    assert out.get_msgId() == 511
    assert out.get_srcSystem() == 3
    assert out.id == 7 and out.timestamp == 123456
    assert out.pos_std == pytest.approx([0.1, 0.1, 0.3])


def test_common_messages_present() -> None:
    m = load_dialect()
    assert m.MAVLINK_MSG_ID_MISSION_ITEM_INT == 73
    assert m.MAVLINK_MSG_ID_HEARTBEAT == 0


@pytest.mark.parametrize(
    ("msg_id", "name"),
    [(152, "MEMINFO"), (163, "AHRS"), (164, "SIMSTATE"), (178, "AHRS2"),
     (193, "EKF_STATUS_REPORT")],  # fmt: skip
)
def test_ardupilot_messages_decode(msg_id: int, name: str) -> None:
    """The ids ArduCopter SITL sends that used to come out as UNKNOWN_<id>."""
    m = load_dialect()
    cls = m.mavlink_map[msg_id]
    assert cls.msgname == name
    msg = cls(*[0 for _ in cls.fieldnames])  # these messages have scalar fields only
    frame = msg.pack(m.MAVLink(None, srcSystem=1, srcComponent=1))
    (out,) = m.MAVLink(None).parse_buffer(frame)
    assert out.get_type() == name
