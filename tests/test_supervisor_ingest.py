"""A slow world build never stalls telemetry ingest (issue 5, SwarmSupervisor).

The supervisor runs on a feed:// link (no sockets) with the world builds in a worker
thread, streaming (`_stream_step`) and batch (`_build`). That function is replaced by one
that, on its first call,
signals that it started and then blocks in the worker until the test releases it (a
stand-in for a merge that takes seconds). While that build is stuck, the test feeds a
stream of MAVLink frames (LOCAL_POSITION_NED, ATTITUDE, tag detections) and checks that
every one is folded into the drone's DroneRecord before the build is let go; then that
the stuck build publishes and the next build includes everything fed meanwhile.

No wall-clock sleeps: the test waits on events and futures, each with a timeout.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import numpy as np
import pytest

import droneswarm.swarm.supervisor as supervisor_mod
from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.supervisor import SwarmSupervisor
from droneswarm.world import WorldModel
from droneswarm.world.build import WorldBuild

D = load_dialect()
SYSID = 1
URL = "feed://ingest-test"
T0_US = 1_000_000  # link (receive) time of the first frame
PERIOD_US = 100_000  # telemetry at 10 Hz
BLOCK_TIMEOUT_S = 10.0  # the stuck build gives up after this (the test fails before)
WAIT_S = 5.0  # every wait in the test


class _Vehicle:
    """Packs one vehicle's frames with the droneswarm dialect."""

    def __init__(self, sysid: int) -> None:
        self.mav = D.MAVLink(None, srcSystem=sysid, srcComponent=1)

    def heartbeat(self) -> bytes:
        return bytes(
            D.MAVLink_heartbeat_message(
                D.MAV_TYPE_QUADROTOR, D.MAV_AUTOPILOT_PX4, 129, 0, D.MAV_STATE_ACTIVE, 3
            ).pack(self.mav)
        )

    def tick(self, k: int) -> list[bytes]:
        """Frames of tick k: ATTITUDE, LOCAL_POSITION_NED and, every other tick, a tag."""
        ms = k * PERIOD_US // 1000
        x_m = 0.5 * k
        frames = [
            D.MAVLink_attitude_message(ms, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0),
            D.MAVLink_local_position_ned_message(ms, x_m, 0.0, -15.0, 5.0, 0.0, 0.0),
        ]
        if k % 2 == 0 and k > 0:  # boot-time stamp a little before this pose
            frames.append(
                D.MAVLink_target_relative_message(
                    ms * 1000 - 20_000, 7, D.TARGET_OBS_FRAME_LOCAL_NED,
                    20.0, 5.0, 0.0, [0.1, 0.1, 0.2], 0.0, [1, 0, 0, 0], [1, 0, 0, 0],
                    D.LANDING_TARGET_TYPE_VISION_FIDUCIAL,
                )
            )  # fmt: skip
        return [bytes(f.pack(self.mav)) for f in frames]


class _StuckBuild:
    """A `_build` whose first call blocks in the worker thread until released."""

    def __init__(self, loop: asyncio.AbstractEventLoop, name: str) -> None:
        self.loop = loop
        self.started: asyncio.Future[None] = loop.create_future()
        self.release = threading.Event()
        self.finished = threading.Event()
        self.calls = 0
        self._real = getattr(supervisor_mod, name)

    def __call__(self, *args: Any) -> WorldBuild:
        self.calls += 1
        first = self.calls == 1
        if first:
            self.loop.call_soon_threadsafe(_resolve, self.started)
            if not self.release.wait(BLOCK_TIMEOUT_S):
                raise TimeoutError("the test never released the stuck build")
        try:
            return self._real(*args)
        finally:
            if first:
                self.finished.set()


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


async def _next_world(sup: SwarmSupervisor, newer_than: int) -> WorldModel:
    async with asyncio.timeout(WAIT_S):
        async for world in sup.world():
            if world.version > newer_than:
                return world
    raise AssertionError("world() ended")


def _settings(streaming: bool) -> SwarmSettings:
    return SwarmSettings().override(["supervisor.world_interval_s=0.01",
                                     f"supervisor.streaming={str(streaming).lower()}"])


@pytest.mark.parametrize("streaming", [True, False])
async def test_ingest_keeps_up_while_a_world_build_is_stuck(
    monkeypatch: pytest.MonkeyPatch, streaming: bool
) -> None:
    name = "_stream_step" if streaming else "_build"
    stuck = _StuckBuild(asyncio.get_running_loop(), name)
    monkeypatch.setattr(supervisor_mod, name, stuck)
    vehicle = _Vehicle(SYSID)
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    async with SwarmSupervisor.from_settings([URL], _settings(streaming), origin=origin,
                                             expected_sysids=[SYSID]) as sup:
        link = sup.links[URL]
        t_us = T0_US

        def feed(frames: list[bytes]) -> None:
            nonlocal t_us
            for f in frames:
                link.feed(f, t_us, boundary=True)
            t_us += PERIOD_US

        feed([vehicle.heartbeat(), *vehicle.tick(0)])
        assert await sup.wait_for_drones(1, timeout_s=WAIT_S) == [SYSID]
        await sup.drain(timeout_s=WAIT_S)
        record = sup.records[SYSID]
        assert record.last_pose is not None and record.last_pose.time_us == 0

        # the world loop sees a dirty record and starts a build, which gets stuck
        await asyncio.wait_for(stuck.started, WAIT_S)
        assert sup.latest is None

        # 30 s of telemetry while the build is stuck: all of it is folded in at once
        n_ticks = 300
        for k in range(1, n_ticks + 1):
            feed(([vehicle.heartbeat()] if k % 10 == 0 else []) + vehicle.tick(k))
            if k % 50 == 0:  # the ingest tasks run between bursts, as on a live link
                await sup.drain(timeout_s=WAIT_S)
                assert record.last_pose is not None
                assert record.last_pose.time_us == k * PERIOD_US
        await sup.drain(timeout_s=WAIT_S)
        assert not stuck.finished.is_set(), "the build must still be stuck"
        assert sup.latest is None, "nothing may have been published yet"
        assert record.last_pose is not None
        last_us = n_ticks * PERIOD_US
        assert record.last_pose.time_us == last_us
        np.testing.assert_allclose(record.last_pose.position_ned_m, [0.5 * n_ticks, 0.0, -15.0])
        n_tags = sum(1 for o in record.observations if o.kind == "tag")
        assert n_tags == n_ticks // 2, record.observations[-1:] if record.observations else None
        assert sup.adapters[SYSID].state.events_dropped == 0

        # let the stuck build go: it publishes what it was given (the first pose) ...
        stuck.release.set()
        first = await _next_world(sup, 0)
        assert first.drones[SYSID].time_us == 0
        # ... and a later build includes everything fed while it was stuck (streaming cuts
        # hold what was received before their line: one more frame moves the feed's clock)
        feed([vehicle.heartbeat()])
        world = first
        while world.drones[SYSID].time_us < last_us:
            world = await _next_world(sup, world.version)
        assert world.drones[SYSID].time_us == last_us
        assert stuck.calls >= 2


def test_a_version_shows_the_origin_only_once_its_inputs_hold_the_event_it_came_from(
) -> None:
    """The world origin comes from the first GLOBAL_POSITION_INT the supervisor folds. A
    version cut before that event but built after it arrived must not show it (a replay
    builds that version before the event arrives: an ArduCopter flight's version 1
    differed on replay by its origin alone)."""
    from world_synth import ORIGIN, fleet_events

    from droneswarm.mavlink.events import GlobalPositionEvent
    from droneswarm.world.records import DroneRecord

    sup = SwarmSupervisor(["udpin://127.0.0.1:0"])
    events = fleet_events(3, n_drones=2)
    records = {s: DroneRecord(s, sup.build_settings.mapping, None) for s in events}
    sup.records.update(records)
    first_gps = next(i for i, e in enumerate(events[1]) if isinstance(e, GlobalPositionEvent))
    for ev in events[1][:first_gps]:
        sup._on_event(1, records[1], ev)
    before = {s: r.inputs() for s, r in records.items()}  # the cut: no GPS event yet
    assert sup._origin_of(before) == GeoOrigin(0.0, 0.0, 0.0)
    for ev in events[1][first_gps:]:
        sup._on_event(1, records[1], ev)
    assert sup.origin is not None and sup.origin != GeoOrigin(0.0, 0.0, 0.0)
    assert sup._origin_of(before) == GeoOrigin(0.0, 0.0, 0.0)  # built late: still none
    after = {s: r.inputs() for s, r in records.items()}
    assert sup._origin_of(after) == sup.origin
    given = SwarmSupervisor(["udpin://127.0.0.1:0"], origin=ORIGIN)  # a given origin holds
    assert given._origin_of(before) == ORIGIN


def test_a_replay_takes_the_origin_the_live_run_recorded_whichever_gps_event_comes_first(
) -> None:
    """Which drone's first GPS event the supervisor folds first can differ between a run
    and its replay (two ArduCopters' replays differed by their 10 m spacing): a replay
    given the recorded (origin, sysid, event count) keeps it, and a version shows it only
    once its inputs hold that event."""
    from world_synth import ORIGIN, fleet_events

    from droneswarm.mavlink.events import GlobalPositionEvent
    from droneswarm.world.records import DroneRecord

    events = fleet_events(3, n_drones=1)
    first = next(i for i, e in enumerate(events[1]) if isinstance(e, GlobalPositionEvent))
    sup = SwarmSupervisor(["udpin://127.0.0.1:0"], origin_event=(ORIGIN, 1, first + 1))
    records = {1: DroneRecord(1, sup.build_settings.mapping, sup.origin),
               2: DroneRecord(2, sup.build_settings.mapping, sup.origin)}
    sup.records.update(records)
    other = GlobalPositionEvent(2, 0, 0, ORIGIN.lat_deg + 1e-4, ORIGIN.lon_deg, 0.0, 20.0,
                                np.zeros(3), 0.0)
    sup._on_event(2, records[2], other)  # another drone's fix folded first on replay
    assert sup.origin == ORIGIN
    assert sup._origin_of({s: r.inputs() for s, r in records.items()}) == GeoOrigin(0, 0, 0)
    for ev in events[1][: first + 1]:
        sup._on_event(1, records[1], ev)
    assert sup._origin_of({s: r.inputs() for s, r in records.items()}) == ORIGIN
