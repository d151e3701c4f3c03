"""Bad MCAP input: clear LogErrors naming file and offset, and everything readable still read."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from logs_fixtures import T0_US, flight_frames, write_full_log
from mcap.reader import make_reader
from mcap.writer import Writer

from droneswarm.errors import DroneswarmError
from droneswarm.logs import FlightLog, LogError, recover


def _raw_count(path: Path) -> int:
    with FlightLog(path) as log:
        return sum(1 for f in log.raw_frames() if f.direction == "rx")


def test_not_an_mcap_file(tmp_path: Path) -> None:
    for name, data in (("text.mcap", b"hello, this is not a log\n"), ("empty.mcap", b""),
                       ("tlog.mcap", bytes(range(256)))):
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(LogError, match="not an MCAP file") as ei:
            FlightLog(p)
        assert ei.value.offset == 0 and ei.value.path == p
        assert isinstance(ei.value, DroneswarmError)
    with pytest.raises(LogError, match="cannot open"):
        FlightLog(tmp_path / "nope.mcap")


def test_newer_mcap_major_version(tmp_path: Path, full_log: Path) -> None:
    data = bytearray(full_log.read_bytes())
    data[5] = ord("1")
    p = tmp_path / "v1.mcap"
    p.write_bytes(bytes(data))
    with pytest.raises(LogError, match="newer") as ei:
        FlightLog(p)
    assert ei.value.offset == 5


def test_newer_droneswarm_format_version(tmp_path: Path) -> None:
    p = tmp_path / "future.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("droneswarm", {"format_version": "99"})
        w.finish()
    with pytest.raises(LogError, match="format version 99 is newer"):
        FlightLog(p)


def test_unknown_encoding_channel_is_reported_and_the_rest_read(tmp_path: Path) -> None:
    p = tmp_path / "mixed.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("pkg.Thing", "protobuf", b"\x0a\x00")
        pb = w.register_channel("/thing", "protobuf", sid)
        js = w.register_channel("/ok", "json", 0)
        for i in range(5):
            w.add_message(pb, i, b"\x08\x01", i)
            w.add_message(js, i, json.dumps({"i": i}).encode(), i)
        w.finish()
    with FlightLog(p) as log:
        assert len(log.problems) == 1
        assert "'/thing'" in str(log.problems[0]) and "protobuf" in str(log.problems[0])
        assert [m.decoded["i"] for m in log.messages()] == [0, 1, 2, 3, 4]
        with pytest.raises(LogError, match="cannot decode"):
            list(log.messages(["/thing"]))
    with pytest.raises(LogError, match="cannot decode"):
        FlightLog(p, strict=True)


def test_corrupt_chunk_is_skipped_and_named(tmp_path: Path) -> None:
    src = tmp_path / "f.mcap"
    write_full_log(src, flight_frames(4, 50.0, 10.0), chunk_size=8 * 1024)
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    assert len(chunks) > 4
    bad = chunks[2]
    data = bytearray(src.read_bytes())
    mid = bad.chunk_start_offset + bad.chunk_length // 2
    data[mid : mid + 16] = bytes(16)  # zero 16 bytes of compressed data
    p = tmp_path / "corrupt.mcap"
    p.write_bytes(bytes(data))
    total = _raw_count(src)
    with FlightLog(p) as log:
        frames = list(log.raw_frames())
        offsets = [e.offset for e in log.problems]
    assert bad.chunk_start_offset in offsets
    assert all("corrupt chunk" in str(e) for e in log.problems)
    assert 0 < len(frames) < total  # one chunk lost, the rest read
    assert total - len(frames) <= 8 * 1024 // 20  # at most one chunk's worth


def test_truncation_anywhere_reads_a_prefix(tmp_path: Path) -> None:
    """Cut a log at 40 seeded offsets: never a crash, always a prefix of the frames."""
    src = tmp_path / "f.mcap"
    write_full_log(src, flight_frames(2, 50.0, 8.0), chunk_size=4096)
    with FlightLog(src) as log:
        order = [m.data for m in log.messages() if m.topic.startswith("/mavlink/raw/rx")]
    data = src.read_bytes()
    rng = random.Random(4)
    last = -1
    for i, cut in enumerate(sorted(rng.randrange(8, len(data)) for _ in range(40))):
        p = tmp_path / f"cut{i}.mcap"
        p.write_bytes(data[:cut])
        with FlightLog(p) as log:
            got = [f.data for f in log.raw_frames() if f.direction == "rx"]
            if cut < len(data) - 8:
                assert not log.complete
                assert log.problems and log.problems[0].offset is not None
        assert got == order[: len(got)]
        assert len(got) >= last  # more file, never fewer frames
        last = len(got)
        rep = recover(p)
        assert rep.out is not None and rep.out.exists()
        assert _raw_count(rep.out) == len(got)
        with FlightLog(rep.out) as rlog:
            assert rlog.complete and rlog.problems == []
    assert T0_US > 0


def test_recover_a_complete_log_writes_nothing_and_never_overwrites(full_log: Path) -> None:
    rep = recover(full_log)
    assert rep.was_complete and rep.out is None and rep.bytes_lost == 0
    assert "nothing written" in str(rep) and rep.per_topic["/swarm/world"] == 3
    out = full_log.with_name("copy.mcap")
    rep2 = recover(full_log, out)
    assert rep2.out == out and _raw_count(out) == _raw_count(full_log)
    with pytest.raises(LogError, match="overwrite"):
        recover(full_log, out)
