""".tlog reading and import, checked against pymavlink's own reading of the file."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import pytest

from droneswarm.logs import (
    FlightLog,
    LogError,
    import_tlog,
    read_tlog,
    recorded_links,
    replay_frames,
)
from droneswarm.logs.tlog import tlog_parser
from droneswarm.mavlink.raw import RawFrame


@pytest.fixture
def tlog(shared_data: Path) -> Path:
    p = shared_data / "tlogs" / "arduplane_vtol_sitl.tlog"
    if not p.is_file():
        pytest.fail(f"{p} is missing from the public data folder")
    return p


def _pymavlink_reading(path: Path) -> list[tuple[str, int, int, float, float]]:
    """(type, time_us, sysid, lat, lon) of every message as mavutil reads the file."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    out = []
    try:
        while True:
            m = conn.recv_msg()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            lat = getattr(m, "lat", 0) if m.get_type() == "GLOBAL_POSITION_INT" else 0
            lon = getattr(m, "lon", 0) if m.get_type() == "GLOBAL_POSITION_INT" else 0
            out.append((m.get_type(), round(m._timestamp * 1e6), m.get_srcSystem(), lat, lon))
    finally:
        conn.close()
    return out


def test_read_tlog_matches_pymavlink(tlog: Path) -> None:
    ref = _pymavlink_reading(tlog)
    problems: list[LogError] = []
    frames = list(read_tlog(tlog, problems))
    assert problems == []
    mav = tlog_parser()
    mine = []
    for f in frames:
        for m in mav.parse_buffer(f.data) or []:
            mine.append((m.get_type(), f.time_us, m.get_srcSystem()))
    assert Counter(t for t, *_ in mine) == Counter(t for t, *_ in ref)
    assert [(t, us, s) for t, us, s, *_ in ref] == mine  # times exact to the microsecond
    assert len(ref) > 20_000
    assert frames[0].link == "tlog://arduplane_vtol_sitl.tlog"


def test_import_location_fix_track_matches_global_position_int(tlog: Path,
                                                               tmp_path: Path) -> None:
    rep = import_tlog(tlog, tmp_path / "imp.mcap")
    ref = _pymavlink_reading(tlog)
    gpi = [(us, lat / 1e7, lon / 1e7) for t, us, _, lat, lon in ref if t == "GLOBAL_POSITION_INT"]
    assert rep.location_fixes == len(gpi) > 100
    assert rep.messages_by_type == dict(Counter(t for t, *_ in ref))
    assert "LocationFix" in str(rep)
    with FlightLog(tmp_path / "imp.mcap") as log:
        fixes = [(m.time_us, m.decoded["latitude"], m.decoded["longitude"])
                 for m in log.messages(["/drone/1/fix"])]
        raw = list(log.raw_frames())
    assert fixes == gpi
    assert [f.data for f in raw] == [f.data for f in read_tlog(tlog)]


def test_bad_frames_are_counted_with_offsets_and_the_rest_read(tlog: Path,
                                                               tmp_path: Path) -> None:
    data = bytearray(tlog.read_bytes()[:200_000])
    good = list(read_tlog(tlog))
    # locate record boundaries, then damage the magic byte of record 10 and insert junk
    offsets, pos = [], 0
    for f in good:
        offsets.append(pos)
        pos += 8 + len(f.data)
        if pos > 150_000:
            break
    data[offsets[10] + 8] = 0x00
    junk_at = offsets[100]
    data[junk_at:junk_at] = b"\x01\x02garbage!"
    data += b"\x00\x00\x01"  # trailing partial record
    p = tmp_path / "bad.tlog"
    p.write_bytes(bytes(data))
    problems: list[LogError] = []
    frames = list(read_tlog(p, problems))
    bad_offsets = [e.offset for e in problems]
    assert offsets[10] in bad_offsets and junk_at in bad_offsets
    assert len(problems) == 3
    assert [f.data for f in frames[:10]] == [f.data for f in good[:10]]
    assert [f.data for f in frames[10:20]] == [f.data for f in good[11:21]]  # resynced
    n_whole = sum(1 for o in offsets if o < 150_000)
    assert len(frames) >= n_whole - 1


async def test_replay_accepts_a_tlog_directly(tlog: Path) -> None:
    got: list[RawFrame] = []
    stats = await replay_frames(tlog, got.append)
    assert stats.frames == len(got) == len(list(read_tlog(tlog)))
    assert stats.recorded_s > 100 and stats.speedup > 50
    assert "replayed" in str(stats)
    assert recorded_links(tlog) == ["tlog://arduplane_vtol_sitl.tlog"] == list(stats.per_link)
