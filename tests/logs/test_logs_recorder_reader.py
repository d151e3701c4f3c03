"""Recorder -> reader round trips: every channel, exact values, order, metadata, errors."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from logs_fixtures import T0_US, flight_frames, sample_world, write_full_log
from mcap.reader import make_reader

from droneswarm.logs import FlightLog, FlightRecorder, LogError
from droneswarm.logs.reader import LogMessage
from droneswarm.logs.worldcodec import world_to_json
from droneswarm.mavlink.raw import RawFrame


def test_raw_frames_come_back_byte_for_byte_in_time_order(tmp_path: Path) -> None:
    frames = flight_frames(4, 30.0, 3.0)
    path = tmp_path / "f.mcap"
    write_full_log(path, frames)
    with FlightLog(path) as log:
        assert log.complete and log.problems == []
        back = list(log.raw_frames())
    rx = [f for f in back if f.direction == "rx"]
    assert rx == frames  # same bytes, exact microseconds, link name, in time order
    assert [f for f in back if f.direction == "tx"][0].time_us == T0_US + 5


def test_channels_layout_and_counts_match_the_mcap_library(full_log: Path) -> None:
    with FlightLog(full_log) as log:
        chans = {c.topic: c for c in log.channels()}
    assert chans["/drone/1/fix"].schema_name == "foxglove.LocationFix"
    assert chans["/drone/1/pose"].schema_name == "foxglove.PoseInFrame"
    assert chans["/drone/1/tf"].schema_name == "foxglove.FrameTransform"
    assert chans["/swarm/landmarks"].schema_name == "foxglove.SceneUpdate"
    assert chans["/swarm/posegraph"].schema_name == "foxglove.SceneUpdate"
    assert chans["/events"].schema_name == "foxglove.Log"
    assert chans["/drone/1/mission_map"].schema_name == "foxglove.GeoJSON"
    assert chans["/swarm/world"].schema_name == "droneswarm.WorldModel"
    raw = chans["/mavlink/raw/rx/udpin://127.0.0.1:14550"]
    assert raw.message_encoding == "mavlink-raw"
    assert raw.metadata == {"link": "udpin://127.0.0.1:14550", "direction": "rx"}
    with open(full_log, "rb") as f:
        lib = Counter(ch.topic for _, ch, _ in make_reader(f).iter_messages())
    assert {t: c.message_count for t, c in chans.items()} == dict(lib)
    assert lib["/mavlink/raw/rx/udpin://127.0.0.1:14550"] == 80
    assert lib["/swarm/world"] == 3


def test_messages_are_time_ordered_and_filtered(full_log: Path) -> None:
    with FlightLog(full_log) as log:
        allm = list(log.messages())
        times = [m.log_time_ns for m in allm]
        assert times == sorted(times)
        part = list(log.messages(["/drone/1/pose"], start_us=T0_US + 1, end_us=T0_US + 1_000_000))
    assert [m.time_us for m in part] == [T0_US + 500_000]
    assert isinstance(part[0], LogMessage)
    assert part[0].decoded["pose"]["position"] == {"x": 1.0, "y": 0.5, "z": -30.0}


def test_world_models_are_bit_exact(full_log: Path) -> None:
    with FlightLog(full_log) as log:
        worlds = list(log.world_models())
        assert [w.version for w in worlds] == [1, 2, 3]
        w = log.world_at_us(T0_US + 600_000)
        assert w is not None and w.version == 2
        assert log.world_at_us(T0_US - 1) is None
    ref = sample_world(2, T0_US + 500_000)
    assert world_to_json(w) == world_to_json(ref)
    for tid, lm in ref.landmarks.items():
        assert lm.position_m.tobytes() == w.landmarks[tid].position_m.tobytes()
        assert lm.cov_m2.tobytes() == w.landmarks[tid].cov_m2.tobytes()
    assert math.isnan(w.drones[2].battery_pct) and w.drones[2].faulty


def test_foxglove_payloads(full_log: Path) -> None:
    with FlightLog(full_log) as log:
        by = {m.topic: m.decoded for m in log.messages()}
    fix = by["/drone/1/fix"]
    assert fix["position_covariance_type"] == 3
    # NED diag(1, 2, 4) -> ENU diag(2, 1, 4)
    assert fix["position_covariance"] == [2.0, 0, 0, 0, 1.0, 0, 0, 0, 4.0]
    assert fix["timestamp"] == {"sec": (T0_US + 1_000_000) // 1_000_000, "nsec": 0}
    lms = by["/swarm/landmarks"]
    assert lms["deletions"][0]["type"] == 1 and len(lms["entities"]) == 3
    ent = lms["entities"][0]
    assert ent["id"] == "tag1" and "σ=" in ent["texts"][0]["text"]
    size = ent["spheres"][0]["size"]
    sig = sorted(np.sqrt(np.linalg.eigvalsh(np.diag([0.01, 0.02, 0.04]) + 1e-3)) * 4)
    assert sorted(size.values()) == pytest.approx(sig)
    pg = by["/swarm/posegraph"]["entities"][0]["lines"]
    assert [len(li["points"]) for li in pg] == [4, 2]
    assert by["/events"]["level"] == 3 and by["/events"]["name"] == "fusion"
    assert '"LineString"' in by["/drone/1/mission_map"]["geojson"]
    items = by["/drone/1/mission"]["items"]
    assert items[1]["param4"] == "NaN" and items[1]["x"] == 473987420


def test_metadata_config_scenario_versions(full_log: Path) -> None:
    with FlightLog(full_log) as log:
        md = log.metadata()
        assert md["droneswarm"]["format_version"] == "1"
        for pkg in ("droneswarm", "pymavlink", "numpy", "gtsam", "mcap"):
            assert md["droneswarm"][pkg]
        assert log.config() == {"fusion": {"gate": 0.99}, "n": 2}
        att = log.attachments()
    assert b'"drones": 2' in att["scenario.json"]
    assert b'"gate": 0.99' in att["config.json"]


def test_never_overwrites_and_folder_path(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(LogError, match="overwrite"):
        FlightRecorder(path, config={})
    assert path.read_bytes() == b"precious"
    with FlightRecorder(tmp_path, config={}) as rec:
        rec.tap(RawFrame(1, "feed://a", "rx", b"\xfd"))
    assert (tmp_path / "flight.mcap").exists()
    with pytest.raises(LogError, match="cannot create"):
        FlightRecorder(tmp_path / "missing" / "f.mcap", config={})


def test_bad_calls_raise_clear_errors_and_recording_goes_on(tmp_path: Path) -> None:
    with FlightRecorder(tmp_path / "f.mcap", config={}) as rec:
        with pytest.raises(LogError, match="position_m must have shape"):
            rec.write_pose(1, T0_US, np.zeros(2), 0.0)
        with pytest.raises(LogError, match="not JSON"):
            rec.write_json("/x", T0_US, {"v": float("nan")})
        with pytest.raises(LogError, match="unknown schema"):
            rec.write_json("/x", T0_US, {"v": 1}, schema="pkg.Nope")
        rec.write_log(T0_US, "info", "t", "still fine")
    with pytest.raises(LogError, match="already finished"):
        rec.write_log(T0_US, "info", "t", "late")
    with FlightLog(tmp_path / "f.mcap") as log:
        assert [m.decoded["message"] for m in log.messages(["/events"])] == ["still fine"]


async def test_async_context_manager(tmp_path: Path) -> None:
    async with FlightRecorder(tmp_path / "a.mcap", config={"x": 1}) as rec:
        for f in flight_frames(1, 10.0, 1.0):
            rec.tap(f)
    with FlightLog(tmp_path / "a.mcap") as log:
        assert log.complete and len(list(log.raw_frames())) == 10


def test_nan_landmark_and_unencodable_world_do_not_stop_the_log(tmp_path: Path) -> None:
    w = sample_world(1)
    lm = w.landmarks[1]
    nan_lm = type(lm)(1, np.array([np.nan, 0.0, 0.0]), lm.cov_m2, 1, 0, "information-sum")
    w_nan = type(w)(2, T0_US + 1, w.origin, {**w.landmarks, 1: nan_lm}, w.targets, w.drones)
    w_bad = type(w)(3, T0_US + 2, w.origin, notes=({1, 2},))  # type: ignore[arg-type]
    with FlightRecorder(tmp_path / "f.mcap", config={}) as rec:
        rec.write_world(w_nan)
        rec.write_world(w_bad)
        rec.write_world(sample_world(4, T0_US + 3))
        with pytest.raises(LogError, match="needs a WorldModel"):
            rec.write_world({"version": 1})  # type: ignore[arg-type]
    assert rec.bad_items == 1
    with FlightLog(tmp_path / "f.mcap") as log:
        assert [x.version for x in log.world_models()] == [2, 4]
        got = log.world_at_us(T0_US + 1)
        scenes = [m.decoded for m in log.messages(["/swarm/landmarks"])]
    assert got is not None and math.isnan(got.landmarks[1].position_m[0])
    assert [e["id"] for e in scenes[0]["entities"]] == ["tag2", "tag3"]  # the NaN one skipped


def test_raw_sink_records_like_tap_and_keeps_one_order(tmp_path: Path) -> None:
    frames = flight_frames(2, 20.0, 2.0)
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, config={}) as rec:
        rx = rec.raw_sink("udpin://127.0.0.1:14550", "rx")
        tx = rec.raw_sink("udpin://127.0.0.1:14550", "tx")
        for i, f in enumerate(frames):
            if i % 3 == 0:
                rec.tap(f)
            else:
                rx(f.data, f.time_us)
            if i == 40:
                rec.flush()  # a batch boundary in the middle
        tx(b"\xfe\x00", T0_US + 7)
        rec.tap(RawFrame(T0_US + 8, "feed://other", "rx", b"\xfd"))
    with FlightLog(path) as log:
        back = list(log.raw_frames())
    assert back[: len(frames)] == frames
    assert back[-2] == RawFrame(T0_US + 7, "udpin://127.0.0.1:14550", "tx", b"\xfe\x00")
    assert back[-1].link == "feed://other" and rec.frames == len(frames) + 2


def test_a_write_failure_is_reported_not_hidden(tmp_path: Path) -> None:
    rec = FlightRecorder(tmp_path / "f.mcap", config={})
    frames = flight_frames(1, 10.0, 1.0)

    def disk_full(data: bytes) -> int:
        raise OSError(28, "No space left on device")

    rec._w._f.write = disk_full  # type: ignore[method-assign]
    for f in frames:
        rec.tap(f)  # never raises: the tap is on the ingest path
    with pytest.raises(LogError, match="No space left"):
        rec.flush()  # seal -> write fails in the writer thread
    with pytest.raises(LogError, match="writing the log failed"):
        rec.write_log(T0_US, "info", "t", "after the failure")
    rec.tap(frames[0])
    with pytest.raises(LogError, match="messages lost"):
        rec.close()
    assert rec.dropped >= 1
