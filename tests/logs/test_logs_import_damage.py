"""import_tlog on generated and damaged .tlog files: counts, repairs, clean failures."""

from __future__ import annotations

import random
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tlog_fixtures import T0_US, corrupt_crc, tlog_bytes, tlog_records, write_tlog

from droneswarm.errors import DroneswarmError
from droneswarm.logs import FlightLog, LogError, export_tum, import_tlog, read_tlog, replay_frames
from droneswarm.logs import recorder as recorder_mod
from droneswarm.logs.tlog import tlog_link_name
from droneswarm.mavlink.framing import frame_length
from droneswarm.mavlink.tlog import read_tlog_records
from droneswarm.mavlink.transport import open_link


def _pymavlink_bad_data(path: Path) -> int:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n = 0
    try:
        while (m := conn.recv_msg()) is not None:
            n += m.get_type() == "BAD_DATA"
    finally:
        conn.close()
    return n


def test_generated_tlog_imports_with_fixes_only_and_transforms(tmp_path: Path) -> None:
    recs = tlog_records(seconds=20.0, rate_hz=5.0)
    src = write_tlog(tmp_path / "gen.tlog", recs)
    rep = import_tlog(src, tmp_path / "gen.mcap")
    assert rep.frames == len(recs) and rep.bad_frames == 0
    assert rep.no_fix == 15 and rep.location_fixes == 85  # 3 s without a fix at 5 Hz
    assert rep.frame_transforms >= 15  # at most one a second
    with FlightLog(tmp_path / "gen.mcap") as log:
        fixes = [m.decoded for m in log.messages(["/drone/1/fix"])]
        tfs = [m.decoded for m in log.messages(["/drone/1/tf"])]
        assert log.config()["dialect"] == "droneswarm"
    assert all(f["latitude"] != 0 and f["longitude"] != 0 for f in fixes)
    # world = NED at the first fix; local origin is 10 m N, 5 m E of where the fix
    # would put it, and the first fix is at local (6, 3, -20): local -> world = (-6, -3, 20)
    for tf in tfs:
        assert tf["parent_frame_id"] == "world" and tf["child_frame_id"] == "drone1_local"
        t = tf["translation"]
        assert [t["x"], t["y"], t["z"]] == pytest.approx([-6.0, -3.0, 20.0], abs=0.02)


def test_crc_failures_are_counted_like_pymavlink(tmp_path: Path) -> None:
    recs = tlog_records(seconds=10.0)
    bad_idx = sorted(random.Random(5).sample(range(len(recs)), 7))
    for i in bad_idx:
        recs[i] = (recs[i][0], corrupt_crc(recs[i][1]))
    src = write_tlog(tmp_path / "crc.tlog", recs)
    rep = import_tlog(src, tmp_path / "crc.mcap")
    assert rep.bad.crc_errors == 7 == _pymavlink_bad_data(src)
    assert rep.frames == len(recs)  # the raw channel keeps them byte for byte
    assert sum(rep.messages_by_type.values()) == len(recs) - 7


def test_corrupt_first_time_stamp_is_repaired_from_its_neighbour(tmp_path: Path) -> None:
    recs = tlog_records(seconds=4.0)
    recs[0] = (2**64 - 1, recs[0][1])
    recs[7] = (12_345, recs[7][1])  # one in the middle too
    src = write_tlog(tmp_path / "stamp.tlog", recs)
    rep = import_tlog(src, tmp_path / "stamp.mcap")
    assert rep.repaired_stamps == 2 and rep.frames == len(recs)
    times = [f.time_us for f in read_tlog(src)]
    assert times[0] == recs[1][0]  # copied from the one good neighbour
    assert recs[6][0] <= times[7] <= recs[8][0]  # interpolated between its neighbours
    with FlightLog(tmp_path / "stamp.mcap") as log:
        assert log.start_us == T0_US + 100 and log.duration_s < 5.0


def test_truncated_tlog_keeps_every_whole_frame(tmp_path: Path) -> None:
    recs = tlog_records(seconds=2.0)
    data = tlog_bytes(recs)
    src = tmp_path / "cut.tlog"
    src.write_bytes(data[:-5])
    rep = import_tlog(src, tmp_path / "cut.mcap")
    assert rep.frames == len(recs) - 1 and rep.bad.truncated == 1
    assert "cut by the end" in str(rep.problems[0])


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(0, 10**6), st.binary(min_size=1, max_size=300))
def test_garbage_between_records_loses_no_frame(where: int, junk: bytes) -> None:
    recs = tlog_records(seconds=2.0)
    k = where % (len(recs) + 1)
    data = tlog_bytes(recs[:k]) + junk + tlog_bytes(recs[k:])
    got = read_tlog_records(data)
    it = iter(got.frames)  # every original frame, in order (junk may add records)
    assert all(any(f == g for g in it) for _, f in recs)
    assert got.skipped_bytes <= len(junk)


def test_frame_length_reads_v1_v2_and_signed_headers() -> None:
    assert frame_length(bytes([0xFE, 9])) == 17
    assert frame_length(bytes([0xFD, 9, 0])) == 21
    assert frame_length(bytes([0xFD, 9, 1])) == 34
    assert frame_length(bytes([0x00, 9, 1])) == 0
    assert frame_length(bytes([0xFD, 9])) == 0  # incomplete header
    assert frame_length(b"xx" + bytes([0xFE, 3]), 2) == 11


def test_mcap_and_non_tlog_are_refused_by_name(tmp_path: Path, full_log: Path) -> None:
    with pytest.raises(LogError, match="is an MCAP log, not a .tlog") as e:
        import_tlog(full_log, tmp_path / "a.mcap")
    assert isinstance(e.value, DroneswarmError)
    readme = tmp_path / "README.md"
    readme.write_text("# droneswarm\n\nA drone swarm stack. " * 40)
    with pytest.raises(LogError, match="not a .tlog") as e2:
        import_tlog(readme, tmp_path / "b.mcap")
    assert str(readme) in str(e2.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["README.md", "flight.mcap"]


def test_failed_import_leaves_nothing_and_can_be_retried(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    src = write_tlog(tmp_path / "x.tlog")
    out = tmp_path / "out" / "x.mcap"
    out.parent.mkdir()

    def boom(*a: object, **k: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recorder_mod.FlightRecorder, "write_location_fix", boom)
    with pytest.raises(OSError):
        import_tlog(src, out)
    assert list(out.parent.iterdir()) == []
    monkeypatch.undo()
    rep = import_tlog(src, out)
    assert out.is_file() and rep.location_fixes > 0
    with pytest.raises(LogError, match="refusing to overwrite"):
        import_tlog(src, out)


PUBLIC_TLOGS = ("arduplane_vtol_sitl", "ardusub_small", "bruno_2021-12-08", "dronekit_test")


@pytest.mark.parametrize("name", PUBLIC_TLOGS)
async def test_public_tlogs_import_replay_and_export(shared_data: Path, tmp_path: Path,
                                                     name: str) -> None:
    p = shared_data / "tlogs" / f"{name}.tlog"
    if not p.is_file():
        pytest.fail(f"{p} is missing from the public data folder")
    rep = import_tlog(p, tmp_path / f"{p.stem}.mcap")
    assert rep.frames > 0
    with FlightLog(rep.out) as log:
        fixes = [m.decoded for m in log.messages([c.topic for c in log.channels()
                                                  if c.topic.endswith("/fix")])]
        assert log.duration_s < 86_400
        has_pose = any(c.topic.endswith("/pose") for c in log.channels())
        ex = export_tum(log, tmp_path / p.stem)
    assert all(abs(f["latitude"]) + abs(f["longitude"]) > 0 for f in fixes)
    assert len(fixes) == rep.location_fixes
    if has_pose:  # poses and GPS in the log: the world-frame trajectory too
        assert any(k.endswith("_world") and v > 0 for k, v in ex.rows.items()), p.name
    # replay decodes with the import's dialect: ArduPilot messages are not unknown
    async with open_link("feed://replay") as link:
        stats = await replay_frames(rep.out, {tlog_link_name(p): link})
    assert stats.frames == rep.frames
    assert link.stats.unknown_ids == 0 and link.stats.crc_errors == rep.bad.crc_errors


def test_signed_frame_length_in_records() -> None:
    stamp = struct.pack(">Q", T0_US)
    frame = bytes([0xFD, 2, 1, 0, 0, 1, 1, 0, 0, 0, 7, 7, 0xAA, 0xBB]) + bytes(13)
    got = read_tlog_records(stamp + frame + stamp + frame)
    assert got.frames == [frame, frame] and got.problems == []
    assert np.diff(got.times_us).tolist() == [0]
