"""The generated dialect packs TARGET_RELATIVE as upstream defines it and parses it back."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

from droneswarm.mavlink import dialect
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


def test_bytecode_written_where_python_is_told_not_to(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """The generated module's bytecode goes beside it even under PYTHONDONTWRITEBYTECODE
    (compiling its 2.3 MB of source was 0.35 s of every process start), is rewritten when
    the source is newer, and a module that does not compile is named."""
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    py = tmp_path / "gen.py"
    py.write_text("X = 1\n")
    pyc = Path(importlib.util.cache_from_source(str(py)))
    dialect._compile(py)
    assert pyc.is_file()
    first = pyc.read_bytes()
    py.write_text("X = 22\n")
    os.utime(py, (pyc.stat().st_mtime + 10, pyc.stat().st_mtime + 10))
    dialect._compile(py)
    assert pyc.read_bytes() != first
    spec = importlib.util.spec_from_file_location("gen_under_test", py)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.X == 22
    bad = tmp_path / "bad.py"
    bad.write_text("def (:\n")
    with pytest.raises(dialect.DialectError, match="does not compile"):
        dialect._compile(bad)


def test_loaded_dialect_has_bytecode_beside_it() -> None:
    m = load_dialect()
    assert m.__file__ is not None
    assert Path(importlib.util.cache_from_source(m.__file__)).is_file()
