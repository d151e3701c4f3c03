"""logs info / recover / export on complete, truncated and damaged files; the one clock."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from logs_fixtures import T0_US, flight_frames, sample_world

from droneswarm.logs import FlightLog, FlightRecorder, LogError, export_tum, recover
from droneswarm.logs.info import log_info
from droneswarm.mavlink.events import Observation


def _chunked_log(path: Path) -> Path:
    """10 s, 2 drones, small chunks: raw frames, poses, tf (yaw 90 deg, shift), truth."""
    T = np.eye(4)
    T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [100.0, 50.0, 0.0]
    with FlightRecorder(path, config={"k": 1}, chunk_size=4096) as rec:
        for f in flight_frames(2, 20.0, 10.0):
            rec.tap(f)
        for i in range(50):
            t = T0_US + i * 200_000
            for s in (1, 2):
                p = np.array([0.5 * i, 0.1 * i, -20.0])
                if i == 5:
                    rec.write_frame_transform(s, t, T)
                rec.write_pose(s, t, p, 0.2)
                rec.write_truth(s, t, T[:3, :3] @ p + T[:3, 3] + 0.01, 0.2 + math.pi / 2,
                                sim_time_us=i * 200_000)
            if i % 10 == 0:
                rec.write_world(sample_world(i // 10 + 1, 40_000_000 + i), t)
    return path


@pytest.fixture
def chunked(tmp_path: Path) -> Path:
    return _chunked_log(tmp_path / "flight.mcap")


def test_info_of_a_complete_log(chunked: Path) -> None:
    info = log_info(chunked)
    assert info.state == "complete" and not info.damaged and info.off_clock == 0
    assert info.start_us == T0_US + 0 and info.duration_s == pytest.approx(9.95, abs=0.01)
    assert info.metadata["droneswarm"]["format_version"] == "1"
    counts = {c.topic: c.message_count for c in info.channels}
    assert counts["/drone/1/pose"] == 50 and counts["/swarm/world"] == 5
    text = str(info)
    assert "duration 9.95" in text and "metadata config: 1 keys (k)" in text
    with FlightLog(chunked) as log:  # the world's own (vehicle) time is publish_time
        m = next(iter(log.records()))
        assert m[0].log_time >= T0_US * 1000


def test_truncated_log_has_counts_and_duration(chunked: Path, tmp_path: Path) -> None:
    data = chunked.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    info = log_info(cut)
    assert info.state.startswith("incomplete") and info.damaged
    assert all(isinstance(c.message_count, int) for c in info.channels)
    assert 0 < info.messages < log_info(chunked).messages
    assert info.duration_s > 0


def _chunk_offsets(path: Path) -> list[int]:
    with FlightLog(path) as log:
        return sorted(c.offset for c in log.layout.chunks)


def _corrupt(path: Path, out: Path, offset: int, n: int = 16) -> None:
    b = bytearray(path.read_bytes())
    for i in range(offset, offset + n):
        b[i] ^= 0x5A
    out.write_bytes(bytes(b))


def test_corrupt_chunk_is_damage_and_recover_keeps_its_neighbours(chunked: Path,
                                                                    tmp_path: Path) -> None:
    offs = _chunk_offsets(chunked)
    mid = offs[len(offs) // 2]
    bad = tmp_path / "bad.mcap"
    _corrupt(chunked, bad, mid + 60)  # inside the compressed data
    info = log_info(bad)
    assert info.complete and info.damaged and info.state == "damaged"
    assert any("corrupt chunk" in p.detail for p in info.problems)
    total = log_info(chunked).messages
    assert total - 400 < info.messages < total
    rep = recover(bad)
    assert rep.out is not None and rep.out.is_file() and rep.messages == info.messages
    again = log_info(rep.out)
    assert again.state == "complete" and again.messages == info.messages


def test_recover_resynchronises_after_a_broken_record(chunked: Path, tmp_path: Path) -> None:
    offs = _chunk_offsets(chunked)
    k = len(offs) // 3
    data = bytearray(chunked.read_bytes())
    data[offs[k]] = 0xEE  # the chunk's opcode: a record no reader can step over
    bad = tmp_path / "broken.mcap"
    # and no summary either: the linear scan has to get past the damage
    bad.write_bytes(bytes(data[: max(offs) + 4000]))
    rep = recover(bad, tmp_path / "out.mcap")
    assert rep.skipped_bytes > 0 and "resumed at the next intact chunk" in str(rep)
    with FlightLog(tmp_path / "out.mcap") as log:
        times = [m.time_us for m in log.messages(["/drone/1/pose"])]
    assert times[-1] > T0_US + 5_000_000  # chunks after the damage came back
    assert len(times) > 25


def test_world_at_and_ranges_take_seconds_from_the_start(chunked: Path) -> None:
    with FlightLog(chunked) as log:
        assert log.world_at(0.0) is not None and log.world_at(0.0).version == 1
        w = log.world_at(4.1)
        assert w is not None and w.version == 3
        assert log.world_at(log.duration_s).version == 5
        for bad in (-0.1, math.nan, math.inf, 11.0):
            with pytest.raises(LogError, match="world_at time"):
                log.world_at(bad)
        lo, hi = log.time_range_us(2.0, 3.0)
        assert (lo, hi) == (T0_US + 2_000_000, T0_US + 3_000_000)
        with pytest.raises(LogError, match="not after start"):
            log.time_range_us(3.0, 2.0)
        assert len(list(log.raw_frames(lo, hi))) == 2 * 20


def test_off_clock_times_are_counted_not_hidden(tmp_path: Path) -> None:
    obs = Observation(source=1, seq=1, time_us=33_000_000, kind="tag", object_id=3,
                      position_local_m=np.zeros(3), cov_m2=np.eye(3),
                      drone_position_local_m=np.zeros(3), drone_yaw_rad=0.0)
    with FlightRecorder(tmp_path / "f.mcap", config={}) as rec:
        rec.write_detection(T0_US, obs)  # receipt time: on the clock
        rec.write_detection(obs.time_us, obs)  # vehicle time: the old bug
        rec.write_log(T0_US + 1_500_000, "info", "t", "later")
    assert rec.off_clock == 1
    info = log_info(tmp_path / "f.mcap")
    assert info.off_clock == 1 and "not on the Unix clock" in str(info)
    assert info.start_us == T0_US and info.duration_s == 1.5  # the span of the flight
    with FlightLog(tmp_path / "f.mcap") as log:
        pub = [m.publish_time for m, _, _ in log.records()]
    assert pub == [33_000_000_000, 33_000_000_000, (T0_US + 1_500_000) * 1000]


def test_export_writes_world_and_truth_that_evo_compares(chunked: Path, tmp_path: Path) -> None:
    from evo.core import metrics, sync
    from evo.tools import file_interface

    with FlightLog(chunked) as log:
        rep = export_tum(log, tmp_path / "tum")
    assert rep.warnings == [] and rep.rows["drone1_world"] == 45
    assert rep.left_out["drone1_world"] == 5  # before the first transform
    ref = file_interface.read_tum_trajectory_file(str(rep.files["drone1_truth"]))
    est = file_interface.read_tum_trajectory_file(str(rep.files["drone1_world"]))
    ref, est = sync.associate_trajectories(ref, est)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(
        0.01 * math.sqrt(3), abs=1e-6)


def test_export_of_a_damaged_log_warns(chunked: Path, tmp_path: Path) -> None:
    offs = _chunk_offsets(chunked)
    bad = tmp_path / "bad.mcap"
    _corrupt(chunked, bad, offs[2] + 60)
    with FlightLog(bad) as log:
        rep = export_tum(log, tmp_path / "tum")
    assert rep.warnings and "damaged" in rep.warnings[0] and "warning:" in str(rep)


async def test_replay_selects_seconds_from_the_start(chunked: Path, tmp_path: Path) -> None:
    from tlog_fixtures import tlog_records, write_tlog

    from droneswarm.logs import replay_frames

    got: list[int] = []
    stats = await replay_frames(chunked, lambda f: got.append(f.time_us), start_s=2.0, end_s=3.0)
    assert stats.frames == 40 and T0_US + 2_000_000 <= min(got) and max(got) < T0_US + 3_000_000
    with pytest.raises(LogError, match="outside the log"):
        await replay_frames(chunked, got.append, start_s=10.0)
    recs = tlog_records(seconds=10.0)
    src = write_tlog(tmp_path / "r.tlog", recs)
    part: list[int] = []
    await replay_frames(src, lambda f: part.append(f.time_us), start_s=5.0)
    assert min(part) >= recs[0][0] + 5_000_000 and len(part) == len(recs) // 2
    with pytest.raises(LogError, match="end"):
        await replay_frames(src, part.append, start_s=5.0, end_s=1.0)
