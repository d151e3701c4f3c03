"""What the supervisor records (issue 15): one clock, LocationFix only with a fix, the
replay cut from the links, raw frames through the links' raw sinks.

A feed:// link (no sockets) carries one vehicle at receipt times on the Unix clock,
while its own clock (time_boot_ms) starts near zero, as a real autopilot's does. The
log must hold every message at receipt time, the vehicle's times in the messages (and
as publish_time), no LocationFix for GLOBAL_POSITION_INT at lat = lon = 0, and a replay
cut that counts every received chunk.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path

import numpy as np
import pytest

from droneswarm.errors import DroneswarmError
from droneswarm.geo import GeoOrigin
from droneswarm.logs import FlightLog, FlightRecorder
from droneswarm.logs.info import log_info
from droneswarm.logs.inputcodec import TOPIC_INPUTS, InputStreams
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.supervisor import (
    TOPIC_REPLAY_CUT,
    TOPIC_WORLD_FINAL,
    SupervisorError,
    SwarmSupervisor,
)
from droneswarm.world.build import WorldBuild
from droneswarm.world.records import COUNTED, Counted, DroneRecord
from droneswarm.world.versions import ReplayPlan, VersionRecord

D = load_dialect()
URL = "feed://rec-test"
T0_US = 1_765_000_000_000_000  # receipt time of the first frame (Unix us)
PERIOD_US = 100_000
WAIT_S = 5.0


def _frames(mav: object, k: int) -> list[bytes]:
    ms = 1000 + k * 100  # the vehicle's clock: a second after boot
    fix = k >= 5  # no GPS fix for the first half second
    lat, lon = (473977420 + 10 * k, 85455940) if fix else (0, 0)
    msgs = [
        D.MAVLink_heartbeat_message(D.MAV_TYPE_QUADROTOR, D.MAV_AUTOPILOT_PX4, 129, 0, 4, 3),
        D.MAVLink_attitude_message(ms, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0),
        D.MAVLink_local_position_ned_message(ms, 0.5 * k, 0.0, -15.0, 5.0, 0.0, 0.0),
        D.MAVLink_global_position_int_message(ms, lat, lon, 503000, 15000, 0, 0, 0, 0),
    ]
    if k % 2 == 0 and k > 0:
        msgs.append(D.MAVLink_target_relative_message(
            ms * 1000 - 20_000, 7, D.TARGET_OBS_FRAME_LOCAL_NED, 20.0, 5.0, 0.0,
            [0.1, 0.1, 0.2], 0.0, [1, 0, 0, 0], [1, 0, 0, 0],
            D.LANDING_TARGET_TYPE_VISION_FIDUCIAL))
    return [bytes(m.pack(mav)) for m in msgs]


async def test_one_clock_fixes_only_and_the_cut(tmp_path: Path) -> None:
    mav = D.MAVLink(None, srcSystem=1, srcComponent=1)
    settings = SwarmSettings().override(["supervisor.world_interval_s=0.01"])
    path = tmp_path / "f.mcap"
    chunks = 0
    async with FlightRecorder(path, config=settings.as_dict()) as rec:
        async with SwarmSupervisor.from_settings(
                [URL], settings, origin=GeoOrigin(47.397742, 8.545594, 488.0), recorder=rec,
                expected_sysids=[1]) as sup:
            link = sup.links[URL]
            for k in range(20):
                for f in _frames(mav, k):
                    link.feed(f, T0_US + k * PERIOD_US + chunks, boundary=True)
                    chunks += 1
            await sup.drain(timeout_s=WAIT_S)
            await sup.final_build()
    info = log_info(path)
    assert info.off_clock == 0 and info.state == "complete"
    assert info.start_us is not None and info.start_us >= T0_US
    assert info.duration_s < 2.5  # the feed's 2 s, not 55 years
    with FlightLog(path) as log:
        fixes = [m.decoded for m in log.messages(["/drone/1/fix"])]
        dets = list(log.messages(["/drone/1/detections"]))
        cut = json.loads(next(iter(log.messages([TOPIC_REPLAY_CUT]))).data)["rx_frames"]
        pubs = {ch.topic: m.publish_time for m, ch, _ in log.records()
                if ch.topic in (TOPIC_WORLD_FINAL, "/drone/1/detections")}
        raw = [f for f in log.raw_frames() if f.direction == "rx"]
    assert len(fixes) == 15 and all(f["latitude"] != 0 for f in fixes)
    assert dets and all(d.time_us >= T0_US > d.decoded["time_us"] for d in dets)
    assert pubs["/drone/1/detections"] < T0_US * 1000  # vehicle time as publish_time
    assert pubs[TOPIC_WORLD_FINAL] < T0_US * 1000
    assert cut == {URL: chunks} and len(raw) == chunks


async def test_the_log_holds_every_folded_event_bad_ones_included(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """/swarm/inputs: every event each record folded, in order, bit for bit, with the one
    the record refused (a pose back in time) in its place, and every version's cut
    covered; folded again into a fresh record they give the same record."""
    folded: list[object] = []
    on_event = DroneRecord.on_event

    def spy(self: DroneRecord, ev: object) -> None:
        folded.append(ev)
        on_event(self, ev)  # type: ignore[arg-type]

    monkeypatch.setattr(DroneRecord, "on_event", spy)
    mav = D.MAVLink(None, srcSystem=1, srcComponent=1)
    settings = SwarmSettings().override(["supervisor.world_interval_s=0.01"])
    path = tmp_path / "f.mcap"
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    async with FlightRecorder(path, config=settings.as_dict()) as rec:
        async with SwarmSupervisor.from_settings([URL], settings, origin=origin, recorder=rec,
                                                 expected_sysids=[1]) as sup:
            link = sup.links[URL]
            for k in range(20):
                frames = _frames(mav, k)
                if k == 10:  # a pose from the past: the record refuses it, and counts it
                    frames.append(bytes(D.MAVLink_local_position_ned_message(
                        500, 0.0, 0.0, -15.0, 0.0, 0.0, 0.0).pack(mav)))
                for f in frames:
                    link.feed(f, T0_US + k * PERIOD_US, boundary=True)
                await asyncio.sleep(0)
            await sup.drain(timeout_s=WAIT_S)
            await sup.final_build()
            live = sup.records[1]
            versions = list(sup.versions)
    streams = InputStreams()
    with FlightLog(path) as log:
        for m in log.messages([TOPIC_INPUTS]):
            streams.add(m.decoded)
        warned = [m.decoded["message"] for m in log.messages(["/events"])]
    assert any("goes back in time" in w for w in warned)
    got = streams.events[1]
    assert len(got) == len(folded) == live.n_events
    for a, b in zip(folded, got, strict=True):
        if isinstance(b, Counted):
            assert type(a).__name__ in ("AttitudeEvent", "GpsEvent", "StatusTextEvent",
                                        "DetectionEvent")
            continue
        assert type(a) is type(b)
        for name in a.__slots__:  # type: ignore[attr-defined]
            x, y = getattr(a, name), getattr(b, name)
            assert (x.tobytes() == y.tobytes() if isinstance(x, np.ndarray) else x == y), name
    assert all(streams.covers(v.events) == "" for v in versions)
    monkeypatch.setattr(DroneRecord, "on_event", on_event)
    again = DroneRecord(1, settings.build.mapping, origin)
    for ev in got:
        with contextlib.suppress(DroneswarmError):
            again.on_event(ev)
    again.local_map.flush()
    assert again.n_events == live.n_events
    assert again.local_map.version == live.local_map.version
    a_sub, l_sub = again.inputs().submap, live.inputs().submap
    assert a_sub.kf_poses.tobytes() == l_sub.kf_poses.tobytes()
    assert [o.seq for o in again.observations] == [o.seq for o in live.observations]
    assert len(again.gps_offsets_m) == len(live.gps_offsets_m) > 0


async def test_fold_recorded_names_every_drone_and_refuses_a_short_stream() -> None:
    """A drone a version holds at 0 events (connected, nothing folded yet) gets its record;
    a version that needs more events than the stream holds is refused by name."""
    plan = ReplayPlan([VersionRecord(1, T0_US, "cut", ((1, 2), (2, 0)), False, None, "")])
    settings = SwarmSettings()
    async with SwarmSupervisor.from_settings([URL], settings, replay_plan=plan) as sup:
        n = await sup.fold_recorded({1: [COUNTED, COUNTED]}, [(T0_US, ((1, 2), (2, 0)))])
        assert n == 2 and sorted(sup.records) == [1, 2]
        assert sup.records[1].n_events == 2 and sup.records[2].n_events == 0
        assert await sup.replayed_versions(timeout_s=WAIT_S) == []
        assert [v.version for v in sup.versions] == [1]
    plan = ReplayPlan([VersionRecord(1, T0_US, "cut", ((1, 3),), False, None, "")])
    async with SwarmSupervisor.from_settings([URL], settings, replay_plan=plan) as sup:
        with pytest.raises(SupervisorError, match="drone 1: a version holds 3 events, the "
                                                  "log recorded 2"):
            await sup.fold_recorded({1: [COUNTED, COUNTED]}, [(T0_US, ((1, 3),))])
    async with SwarmSupervisor.from_settings([URL], settings) as sup:
        with pytest.raises(SupervisorError, match="needs a replay plan"):
            await sup.fold_recorded({}, [])


async def _fly_and_record(path: Path, origin: GeoOrigin) -> tuple[WorldBuild, list[int], int]:
    """24 ticks of the feed:// vehicle through a recorded supervisor given `origin`, an
    on-demand version every 6: (the final build, the recorded version numbers, how many
    on-demand builds raised)."""
    mav = D.MAVLink(None, srcSystem=1, srcComponent=1)
    settings = SwarmSettings().override(["supervisor.world_interval_s=0.01"])
    failed = 0
    async with FlightRecorder(path, config=settings.as_dict()) as rec:
        async with SwarmSupervisor.from_settings([URL], settings, origin=origin, recorder=rec,
                                                 expected_sysids=[1]) as sup:
            link = sup.links[URL]
            for k in range(24):
                for f in _frames(mav, k):
                    link.feed(f, T0_US + k * PERIOD_US, boundary=True)
                if k % 6 == 5:
                    await sup.drain(timeout_s=WAIT_S)
                    try:
                        await sup.build_now()
                    except RuntimeError:
                        failed += 1
            await sup.drain(timeout_s=WAIT_S)
            final = await sup.final_build()
            return final, [v.version for v in sup.versions], failed


async def test_a_version_that_failed_live_leaves_the_log_replayable(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A world version whose build raised was never recorded; its number was, in effect,
    skipped, and the replay (which numbers the versions it rebuilds) stopped at the gap
    with the rest of the flight unchecked. The next version now takes the number: the
    replay rebuilds and checks every recorded version."""
    from droneswarm.jobs.replay import ReplayRequest, replay
    from droneswarm.swarm import supervisor as sv

    calls = 0
    step = sv._stream_step

    def failing_once(*args: object) -> object:
        nonlocal calls
        calls += 1
        if calls == 2:
            raise RuntimeError("injected: one world version fails")
        return step(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(sv, "_stream_step", failing_once)
    path = tmp_path / "f.mcap"
    _, numbers, failed = await _fly_and_record(path, GeoOrigin(47.397742, 8.545594, 488.0))
    # the second build failed (a build_now, or a cut version of the world loop, which
    # logs it and goes on) and builds came after it
    assert calls >= 3 and failed <= 1
    assert numbers == list(range(1, len(numbers) + 1))  # no gap where the build failed
    monkeypatch.setattr(sv, "_stream_step", step)
    again = await replay(ReplayRequest(log=path, logs_root=tmp_path / "replays",
                                       reuse_merges=True))
    assert again.version_problems == ()
    assert again.versions_checked == again.versions_recorded >= 3
    assert again.versions_differ == () and again.reproduced


@pytest.mark.parametrize("fast", [True, False])
async def test_a_flight_given_its_origin_replays_with_that_origin(
        tmp_path: Path, fast: bool) -> None:
    """A script that gives the supervisor its world origin (not the first GPS fix's, as
    here: 20 m away) recorded a log whose replay took the first GPS event's instead: every
    version and the final world differed (by 0.56 m in this flight). The log now says the
    origin was given, and the replay uses it."""
    from droneswarm.jobs.replay import ReplayRequest, replay
    from droneswarm.swarm.supervisor import TOPIC_ORIGIN

    path = tmp_path / "f.mcap"
    given = GeoOrigin(47.397742 + 20 / 111_000, 8.545594, 488.0)
    live, _, _ = await _fly_and_record(path, given)
    with FlightLog(path) as log:
        said = [m.decoded for m in log.messages([TOPIC_ORIGIN])]
        assert log_info(path).off_clock == 0  # written at the first event, on its clock
    assert said == [{"lat_deg": given.lat_deg, "lon_deg": given.lon_deg,
                     "alt_m": given.alt_m, "given": True}]
    again = await replay(ReplayRequest(log=path, logs_root=tmp_path / "replays",
                                       reuse_merges=fast))
    assert again.build.world.origin == live.world.origin == given
    assert again.reproduced, again.difference
    assert again.versions_checked == again.versions_recorded >= 4
    assert again.versions_differ == () and again.version_problems == ()
    with FlightLog(again.out_log) as log:  # and the replay's own log says so in turn
        assert [m.decoded for m in log.messages([TOPIC_ORIGIN])] == said
