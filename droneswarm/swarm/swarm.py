"""Swarm: the public handle on a fleet, for the fly job and for mission scripts alike.

It starts the bundled sitl fleet (or takes the URLs of real vehicles), the supervisor
and, when given, the flight recorder; waits until every drone is ready to plan for; then
validates, uploads and flies plans on all drones at once (asyncio.TaskGroup), and tells
the vehicles what to do when a run ends early.

    async with Swarm(FleetSpec(sim=4), settings) as swarm:
        await swarm.ready()                              # pose, home, GPS frame per drone
        build = await swarm.sup.build_now()
        plans = plan_survey(swarm.polygon_m, swarm.homes_m, swarm.origin, swarm.settings.survey)
        report = await swarm.run_phase("survey", plans.plans, build)
        report.flown                                     # the drones that completed it

Frames: GPS drones read mission positions in the world frame. A GPS-denied drone flies
global items as offsets in its own local axes, so its plans are converted with its
`world_from_local`: merged by the world build when known, else the assumed launch frame
(the scenario's start point, yaw unknown and taken as zero).

Signing (droneswarm.swarm.signing): `spec.signing_key` if given, else the settings' key
file, else (the bundled fleet) a key made for the run in `keys_dir` (a temporary folder
when none is given), shared by the fleet and the supervisor; the effective key file is
recorded in `settings.signing.key_file`. Unsigned links are announced once.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import errno
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.errors import DroneswarmError
from droneswarm.geo import GeoOrigin
from droneswarm.logs import FlightRecorder
from droneswarm.mavlink.adapter import DroneAdapter
from droneswarm.mavlink.commands import CommandAck
from droneswarm.mavlink.enums import MAV_LANDED_STATE_ON_GROUND as LANDED_ON_GROUND
from droneswarm.mavlink.readiness import Readiness, ReadinessError, wait_ready
from droneswarm.mavlink.signing import SigningConfig
from droneswarm.mavlink.state import AdapterState
from droneswarm.missions import (
    DroneFrame,
    MissionItem,
    MissionPlan,
    SafetyRules,
    UploadablePlans,
    check_plans,
)
from droneswarm.missions.fence import fence_from_field
from droneswarm.missions.field import Field, load_field
from droneswarm.missions.model import Autopilot
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.signing import FleetSigning, fleet_signing, with_key_file
from droneswarm.swarm.supervisor import SwarmSupervisor
from droneswarm.world.build import WorldBuild


class SwarmError(DroneswarmError):
    """The fleet could not be started, reached, made ready, or flown (the message says
    which drone and which step)."""


@dataclass(frozen=True)
class FleetSpec:
    """Which fleet: exactly one of `sim` (start the scenario's first N bundled sitl drones;
    0: all of them) or `connect` (URLs of real vehicles, SITL or a router). `scenario`:
    the sitl scenario (sim), or, with connect, only the field it holds.
    `field_polygon_ned_m` (N, 2): the area to cover in world NED metres, overriding the
    scenario's; `field`: a field file in lat/lon (GeoJSON polygon, or a QGC .plan's
    geofence / survey polygon) overriding both. With `connect`, homes come from the
    vehicles' HOME_POSITION and the geofence is the field grown by fly.geofence_margin_m,
    refused (naming the home) when a home is outside it."""

    sim: int | None = None
    connect: tuple[str, ...] = ()
    scenario: Path | None = None
    field_polygon_ned_m: np.ndarray | None = None
    signing_key: bytes | SigningConfig | None = None  # None: from the settings (see above)
    field: Path | None = None

    def __post_init__(self) -> None:
        if (self.sim is None) == (not self.connect):
            raise SwarmError("a fleet needs exactly one of sim=N or connect=[URL, ...]")
        if self.sim is not None and self.sim < 0:
            raise SwarmError(f"sim={self.sim}: the number of drones cannot be negative")


@dataclass(frozen=True)
class UploadOutcome:
    """One drone's mission upload: `count` items verified, or `error` saying why not."""

    count: int = 0
    error: str = ""

    @property
    def ok(self) -> bool:
        return not self.error

    def __str__(self) -> str:
        return f"{self.count} items" if self.ok else f"FAILED: {self.error}"


@dataclass(frozen=True)
class DroneOutcome:
    """How one drone's part of a phase ended: `completed` is back on the ground with its
    link up; `finished` also means it had reached its last mission item."""

    sysid: int
    completed: bool
    last_item: int  # furthest mission item it reported (reached or current), -1 none
    total: int
    reason: str = ""  # why it did not complete
    notes: tuple[str, ...] = ()  # what went wrong on the way and was recovered

    @property
    def finished(self) -> bool:
        return self.completed and self.total > 0 and self.last_item >= self.total - 1


@dataclass(frozen=True)
class PhaseReport:
    name: str
    drones: tuple[int, ...]  # the drones that completed it
    wall_s: float
    uploads: Mapping[int, UploadOutcome]
    outcomes: Mapping[int, DroneOutcome] = field(default_factory=dict)

    @property
    def flown(self) -> tuple[int, ...]:
        return self.drones


def grow_polygon(poly: np.ndarray, margin_m: float) -> np.ndarray:
    """A convex polygon (N, 2) pushed out from its centroid by margin_m."""
    c = poly.mean(axis=0)
    out = []
    for p in poly:
        d = p - c
        n = float(np.linalg.norm(d))
        out.append(p + (d / n) * margin_m if n > 0 else p)
    return np.array(out)


def safety_rules(settings: SwarmSettings, polygon_m: np.ndarray) -> SafetyRules:
    """The mission rules of a run: the field grown by the margin, altitudes, separation."""
    f = settings.fly
    return SafetyRules(
        geofence_ned_m=grow_polygon(polygon_m, f.geofence_margin_m), min_alt_m=f.min_alt_m,
        max_alt_m=f.max_alt_m, min_separation_m=f.min_separation_m,
        separation=f.separation,  # type: ignore[arg-type]  # SafetyRules checks the value
    )


def drone_frame(adapter: DroneAdapter, world_from_local: np.ndarray) -> DroneFrame | None:
    """The frame a drone's autopilot reads mission positions in (None: the world frame)."""
    home = adapter.home_global
    if home is None:
        return None
    return DroneFrame(np.asarray(world_from_local, dtype=float), GeoOrigin(*home))


class Swarm:
    """See the module docstring. An async context manager; `aclose()` stops everything it
    started (supervisor, fleet, an opened recorder) and closes nothing it was given."""

    def __init__(self, spec: FleetSpec, settings: SwarmSettings | None = None, *,
                 recorder: FlightRecorder | None = None,
                 open_recorder: Callable[[Swarm], FlightRecorder] | None = None,
                 on_status: Callable[[str], None] | None = None,
                 keys_dir: Path | None = None) -> None:
        """recorder: one the caller owns; or open_recorder(swarm), called once the scenario
        and the effective settings are known and before any frame arrives, whose recorder
        the swarm closes."""
        self.spec = spec
        self.settings = settings or SwarmSettings()
        self.recorder = recorder
        self._open_recorder = open_recorder
        self._status = on_status or (lambda _m: None)
        self.scenario: Any = None  # sitl.scenario.Scenario when there is one
        self.scenario_dict: dict[str, Any] | None = None  # as it was loaded (for the log)
        self.fleet: Any = None  # sitl.fleet.SimFleet when simulated
        self._sup: SwarmSupervisor | None = None
        self.urls: list[str] = list(spec.connect)
        self.origin_hint: GeoOrigin | None = None
        self.polygon_m: np.ndarray | None = (
            None if spec.field_polygon_ned_m is None
            else np.asarray(spec.field_polygon_ned_m, dtype=float))
        self.launch_frames: dict[int, np.ndarray] = {}
        self.sysids: list[int] = []
        self.homes_m: dict[int, np.ndarray] = {}
        self.gps_drones: set[int] = set()
        self.field: Field | None = None  # from spec.field, read before anything connects
        self.fence_m: np.ndarray | None = None  # (M, 2) derived from the field and real homes
        self._stack = contextlib.AsyncExitStack()
        self._keys_dir = keys_dir
        self.signing = FleetSigning(None)

    # ---- lifecycle ------------------------------------------------------------------------
    async def __aenter__(self) -> Swarm:
        try:
            await self._start()
        except BaseException:
            await self.aclose()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._stack.aclose()

    async def _start(self) -> None:
        spec = self.spec
        if spec.field is not None:
            self.field = await asyncio.to_thread(load_field, spec.field)
        if spec.scenario is not None or spec.sim is not None:
            await self._load_scenario()
        await self._resolve_signing()
        if self._open_recorder is not None:
            self.recorder = self._stack.enter_context(self._open_recorder(self))
        if spec.sim is not None:
            await self._start_fleet()
        self._sup = await self._stack.enter_async_context(SwarmSupervisor.from_settings(
            self.urls, self.settings, origin=self.origin_hint, recorder=self.recorder,
            signing_key=self.signing.config,
            expected_sysids=self.fleet.sysids if self.fleet is not None else None))

    async def _resolve_signing(self) -> None:
        spec = self.spec
        if spec.signing_key is not None:
            self.signing = FleetSigning(SigningConfig.coerce(spec.signing_key))
        else:
            keys = self._keys_dir
            if keys is None and spec.sim is not None and self.settings.signing.sim:
                tmp = Path(await asyncio.to_thread(tempfile.mkdtemp, prefix="droneswarm-keys-"))
                self._stack.callback(shutil.rmtree, tmp, ignore_errors=True)
                keys = tmp
            self.signing = await fleet_signing(self.settings.signing,
                                               simulated=spec.sim is not None, keys_dir=keys)
            self.settings = self.settings.replace(
                signing=with_key_file(self.settings.signing, self.signing))
        self._status(self.signing.describe())

    async def _load_scenario(self) -> None:
        from sitl.scenario import default_scenario_path, load_scenario, read_scenario_file

        path = self.spec.scenario or default_scenario_path()
        data = await asyncio.to_thread(read_scenario_file, Path(path))
        if self.spec.sim is not None:
            vehicles = data.get("vehicles", [])
            if self.spec.sim > len(vehicles):  # 0: every vehicle
                raise SwarmError(f"{self.spec.sim} drones asked for, but scenario {path} has "
                                 f"{len(vehicles)} vehicles")
            data = {**data, "vehicles": vehicles[: self.spec.sim or len(vehicles)]}
        self.scenario = load_scenario(data)
        self.scenario_dict = data
        if self.polygon_m is None:
            self.polygon_m = np.array(self.scenario.survey.polygon_ned_m, dtype=float)
        if self.spec.sim is not None:
            self.origin_hint = self.scenario.origin.geo()
            for v in self.scenario.vehicles:
                T = np.eye(4)
                T[:3, 3] = v.start_ned_m  # where the crew put it; its yaw is unknown
                self.launch_frames[v.sysid] = T
            survey = dataclasses.replace(self.settings.survey,
                                         alt_m=self.scenario.survey.altitude_m,
                                         speed_mps=self.scenario.survey.speed_mps)
            self.settings = self.settings.replace(survey=survey)

    async def _start_fleet(self) -> None:
        from sitl.fleet import SimFleet

        sim = self.settings.sim
        push = tuple(_host_port(p) for p in sim.push_to)
        try:
            self.fleet = await self._stack.enter_async_context(SimFleet(
                self.scenario, speedup=sim.speedup, seed=sim.seed, base_port=sim.base_port,
                camera_mode=sim.camera_mode,  # type: ignore[arg-type]
                signing_key=self.signing.config.key if self.signing.config else None,
                push_to=push))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                first, last = sim.base_port + 1, sim.base_port + len(self.scenario.vehicles)
                raise SwarmError(
                    f"UDP ports {first}-{last} on 127.0.0.1 are in use (another fleet "
                    f"running?); pick others with --base-port P or let the system choose "
                    f"with --base-port 0") from None
            raise SwarmError(f"could not start the sitl fleet: {exc}") from None
        self.urls = list(self.fleet.urls)

    @property
    def sup(self) -> SwarmSupervisor:
        if self._sup is None:
            raise SwarmError("the swarm is not started: use `async with Swarm(...)`")
        return self._sup

    @property
    def origin(self) -> GeoOrigin:
        return self.sup.origin or GeoOrigin(0.0, 0.0, 0.0)

    @property
    def truth(self) -> Any:
        """The simulated fleet's ground truth (None for real vehicles)."""
        return self.fleet.truth if self.fleet is not None else None

    # ---- readiness --------------------------------------------------------------------------
    async def ready(self, timeout_s: float | None = None) -> WorldBuild:
        """Wait for every drone (the fleet's, or one per URL), then until each has a pose and
        a home and each GPS drone has enough GPS/odometry pairs for its frame; build a first
        world model and fix homes, GPS drones and (without a field) a default field."""
        sup = self.sup
        n = len(self.fleet.sysids) if self.fleet is not None else len(self.urls)
        self._status(f"waiting for {n} drone(s) on {', '.join(self.urls)}")
        self.sysids = await sup.wait_for_drones(n)
        timeout = self.settings.fly.ready_timeout_s if timeout_s is None else timeout_s
        await self._wait_ready(timeout)
        build = await sup.build_now()
        self.gps_drones = {s for s in self.sysids if s in build.world_from_local}
        frames = self.frames(build)
        self.homes_m = {s: frames[s][:3, 3].copy() for s in self.sysids}
        if self.fleet is None:  # real vehicles: home is where each one is (HOME_POSITION)
            for s in self.sysids:
                home = sup.adapters[s].state.home
                if home is not None:
                    self.homes_m[s] = self.origin.to_ned(*home)
        if self.field is not None:
            self.polygon_m = self.field.to_ned(self.origin)
        if self.polygon_m is None:  # real vehicles without a field: 60 m beside drone 1
            h = self.homes_m[self.sysids[0]]
            self.polygon_m = np.array([[h[0] + 5, h[1]], [h[0] + 65, h[1]],
                                       [h[0] + 65, h[1] + 60], [h[0] + 5, h[1] + 60]])
        if self.fleet is None:  # refused here, before anything is uploaded
            self.fence_m = fence_from_field(self.polygon_m, self.homes_m,
                                            margin_m=self.settings.fly.geofence_margin_m
                                            ).polygon_ned_m
        self._status(f"drones {self.sysids} ready; GPS frames: {sorted(self.gps_drones)}")
        return build

    def autopilots(self) -> dict[int, Autopilot]:
        """sysid -> the mission convention of its autopilot (from its HEARTBEAT)."""
        return {s: "ardupilot" if a.profile.home_in_mission_seq0 else "px4"
                for s, a in self.sup.adapters.items()}

    def missing(self, sysid: int) -> list[str]:
        """What drone `sysid` has not reported yet (empty: ready)."""
        sup = self.sup
        rec, a = sup.records.get(sysid), sup.adapters.get(sysid)
        out = []
        if a is None or rec is None:
            return ["heartbeat"]
        if rec.last_pose is None:
            out.append("local position")
        if a.home_global is None:
            out.append("home position")
        need = self.settings.world.gps_min_samples
        if a.state.gps_fix_type >= 3 and len(rec.gps_offsets_m) < need:
            out.append(f"GPS frame ({len(rec.gps_offsets_m)}/{need} GPS fixes)")
        return out

    async def _wait_ready(self, timeout_s: float) -> None:
        sup = self.sup
        t0 = time.monotonic()
        last_said = t0

        async def vehicle_ready(s: int) -> None:
            """Real vehicles: EKF / GPS / pre-arm state as the vehicle reports it."""
            said: tuple[str, ...] | None = None

            def progress(r: Readiness) -> None:
                nonlocal said
                if r.missing != said:
                    said = r.missing
                    self._status(r.line())

            await wait_ready(sup.adapters[s], timeout_s=timeout_s, on_progress=progress)

        async def one(s: int) -> None:
            if self.fleet is None:
                await vehicle_ready(s)

            def check(_st: AdapterState) -> bool:
                nonlocal last_said
                now = time.monotonic()
                if now - last_said >= 5.0:
                    last_said = now
                    waiting = {d: m for d in self.sysids if (m := self.missing(d))}
                    self._status(f"waiting {now - t0:.0f} s for " + "; ".join(
                        f"drone {d}: {', '.join(m)}" for d, m in sorted(waiting.items())))
                return not self.missing(s)

            await sup.adapters[s].wait_for(check, timeout_s=timeout_s)

        try:
            async with asyncio.TaskGroup() as tg:
                for s in self.sysids:
                    tg.create_task(one(s))
        except* TimeoutError as group:
            refused = [str(e) for e in group.exceptions if isinstance(e, ReadinessError)]
            if refused:  # what the vehicles themselves say is missing
                raise SwarmError("; ".join(refused)
                                 + " (raise fly.ready_timeout_s for slow EKFs)") from None
            late = {s: m for s in self.sysids if (m := self.missing(s))}
            raise SwarmError(
                f"not ready after {timeout_s:g} s: " + "; ".join(
                    f"drone {s} has no {', '.join(m)}" for s, m in sorted(late.items()))
                + " (raise fly.ready_timeout_s for slow EKFs)") from None

    # ---- frames and rules -----------------------------------------------------------------
    def frames(self, build: WorldBuild) -> dict[int, np.ndarray]:
        """world_from_local (4, 4) per drone: built (GPS / merged), else the launch frame."""
        out = {s: np.asarray(T) for s, T in build.world_from_local.items()}
        for s in self.sysids:
            out.setdefault(s, self.launch_frames.get(s, np.eye(4)))
        return out

    def rules(self) -> SafetyRules:
        if self.polygon_m is None:
            raise SwarmError("no field to fly: call ready() first or give a field")
        rules = safety_rules(self.settings, self.polygon_m)
        if self.fence_m is not None:
            rules = dataclasses.replace(rules, geofence_ned_m=self.fence_m)
        return rules

    # ---- upload and fly ---------------------------------------------------------------------
    async def upload(self, cleared: UploadablePlans, build: WorldBuild
                     ) -> dict[int, UploadOutcome]:
        """Upload each cleared plan in its drone's frame and verify it by download, on every
        drone at once (one failure fails no other)."""
        frames = self.frames(build)
        sup = self.sup
        timeout = self.settings.fly.upload_timeout_s

        async def one(sysid: int) -> UploadOutcome:
            adapter = sup.adapters[sysid]
            frame = None if sysid in self.gps_drones else drone_frame(adapter, frames[sysid])
            rows = cleared.upload_rows(sysid, frame)
            try:
                res = await asyncio.wait_for(adapter.upload_and_verify(rows), timeout)
            except TimeoutError:
                return UploadOutcome(error=f"no answer within {timeout:g} s")
            except DroneswarmError as exc:
                return UploadOutcome(error=str(exc))
            if sup.recorder is not None:
                sup.recorder.write_mission(sysid, sup._now_us(), rows)
            return UploadOutcome(res.count)

        return await _each(cleared.sysids, one)

    async def reposition(self, sysid: int, aim_m: np.ndarray, build: WorldBuild,
                         speed_mps: float = -1.0) -> CommandAck:
        """Guided go-to: fly drone `sysid` (airborne) to aim_m, (3,) world NED, and hold
        there. The point is checked against the run's rules as a one-waypoint plan from the
        drone's position (MissionValidationError: nothing is sent) and converted to the
        drone's own frame as an upload would be."""
        world = build.world
        start = world.drones[sysid].position_m if sysid in world.drones else None
        plan = MissionPlan(sysid=sysid, items=(MissionItem.waypoint(aim_m),),
                           origin=world.origin, home_m=self.homes_m[sysid], start_m=start)
        cleared = check_plans({sysid: plan}, self.rules(), world.drones)
        adapter = self.sup.adapters[sysid]
        frame = (None if sysid in self.gps_drones
                 else drone_frame(adapter, self.frames(build)[sysid]))
        row = cleared.upload_rows(sysid, frame)[0]
        return await adapter.reposition(row.x / 1e7, row.y / 1e7, row.z, speed_mps)

    async def fly_one(self, sysid: int, phase: str) -> DroneOutcome:
        """Arm, start the uploaded mission, and follow the drone until it is back on the
        ground (completed) or drops out: no take-off within fly.takeoff_grace_s, a link
        lost for fly.link_lost_replan_s, or still flying after fly.mission_timeout_s."""
        cfg = self.settings.fly
        a = self.sup.adapters[sysid]
        last = -1
        notes: list[str] = []

        def note(st: AdapterState) -> None:
            nonlocal last
            last = max(last, st.mission_reached, st.mission_seq)

        def airborne(st: AdapterState) -> bool:
            note(st)
            return bool(st.armed and st.landed_state != LANDED_ON_GROUND)

        def out(done: bool, why: str = "") -> DroneOutcome:
            return DroneOutcome(sysid, done, last, a.state.mission_total, why, tuple(notes))

        try:
            await a.arm()
            await a.start_mission()
        except DroneswarmError as exc:
            return out(False, f"could not start its mission: {exc}")
        for attempt in (1, 2):
            try:
                await a.wait_for(airborne, timeout_s=cfg.takeoff_grace_s)
                break
            except TimeoutError:
                st = a.state
                if attempt == 1 and not st.armed:
                    # disarmed on the ground before it took off: an autopilot disarms a
                    # landed drone after its disarm delay (PX4 COM_DISARM_LAND, ArduPilot
                    # DISARM_DELAY), which can pass between the arm and the mission start
                    # when the last phase ended in RTL. Armed and started again (arm may
                    # leave AUTO first where the firmware cannot arm in it: ArduCopter)
                    notes.append(f"disarmed on the ground before it took off (mode "
                                 f"{st.mode}); armed and started again")
                    try:
                        await a.arm()
                        await a.start_mission()
                    except DroneswarmError as exc:
                        return out(False, f"disarmed before take-off and could not be "
                                          f"armed again: {exc}")
                    continue
                return out(False, f"did not take off within {cfg.takeoff_grace_s:g} s "
                                  f"(mode {st.mode}, {'armed' if st.armed else 'disarmed'}, "
                                  f"mission item {st.mission_seq}/{st.mission_total})")
        why = await self.until_landed(sysid, note)
        return out(not why, why)

    async def until_landed(self, sysid: int,
                           on_state: Callable[[AdapterState], None] | None = None) -> str:
        """Follow an airborne drone until it is back on the ground with its link up: ""
        then, else why not (still flying after fly.mission_timeout_s, or its link lost
        for fly.link_lost_replan_s). on_state(state) sees every state on the way."""
        cfg = self.settings.fly
        a = self.sup.adapters[sysid]

        def down_or_lost(st: AdapterState) -> bool:
            if on_state is not None:
                on_state(st)
            return (not st.armed and st.landed_state == LANDED_ON_GROUND) or not st.link_up

        while True:
            try:
                st = await a.wait_for(down_or_lost, timeout_s=cfg.mission_timeout_s)
            except TimeoutError:
                return f"still flying after {cfg.mission_timeout_s:g} s"
            if st.link_up:
                return ""
            try:  # the link dropped: give it link_lost_replan_s to come back
                await a.wait_for(lambda st: st.link_up, timeout_s=cfg.link_lost_replan_s)
            except TimeoutError:
                return "lost its link"

    async def fly(self, sysids: Sequence[int], phase: str,
                  on_tick: Callable[[float], None] | None = None) -> dict[int, DroneOutcome]:
        """fly_one on every drone at once; on_tick(progress 0..1) four times a second."""
        tasks: dict[int, asyncio.Task[DroneOutcome]] = {}
        async with asyncio.TaskGroup() as tg:
            for s in sysids:
                tasks[s] = tg.create_task(self.fly_one(s, phase))
            while not all(t.done() for t in tasks.values()):
                if on_tick is not None:
                    on_tick(self.progress(sysids))
                await asyncio.wait(tasks.values(), timeout=0.25)
        return {s: t.result() for s, t in tasks.items()}

    def progress(self, sysids: Sequence[int]) -> float:
        """Share of mission items done over the drones (0..1)."""
        total = 0.0
        for s in sysids:
            st = self.sup.adapters[s].state
            total += min(1.0, (st.mission_reached + 1) / max(1, st.mission_total))
        return total / max(1, len(sysids))

    async def run_phase(self, name: str, plans: Mapping[int, MissionPlan], build: WorldBuild,
                        on_tick: Callable[[float], None] | None = None,
                        on_flying: Callable[[], None] | None = None) -> PhaseReport:
        """Validate every plan (nothing is uploaded if a rule breaks: MissionValidationError),
        upload and verify, then fly the drones whose upload worked (on_flying() first)."""
        t0 = time.monotonic()
        cleared = check_plans(plans, self.rules(), build.world.drones)
        uploads = await self.upload(cleared, build)
        ok = [s for s in cleared.sysids if uploads[s].ok]
        outcomes: dict[int, DroneOutcome] = {
            s: DroneOutcome(s, False, -1, 0, f"mission upload {uploads[s]}")
            for s in cleared.sysids if s not in ok}
        if ok:
            if on_flying is not None:
                on_flying()
            outcomes.update(await self.fly(ok, name, on_tick))
        flown = tuple(s for s in cleared.sysids if outcomes[s].completed)
        return PhaseReport(name, flown, time.monotonic() - t0, uploads,
                           dict(sorted(outcomes.items())))

    async def command_all(self, action: str, timeout_s: float = 5.0) -> dict[int, str]:
        """Tell every drone to hold, rtl or land ("none": nothing); sysid -> what happened."""
        if action == "none" or self._sup is None:
            return {}
        sup = self._sup

        async def one(sysid: int) -> str:
            a = sup.adapters[sysid]
            call = {"hold": a.hold, "rtl": a.return_to_launch, "land": a.land}[action]
            try:
                await asyncio.wait_for(call(), timeout_s)
            except TimeoutError:
                return f"{action}: no answer within {timeout_s:g} s"
            except DroneswarmError as exc:
                return f"{action} refused: {exc}"
            return f"told to {action}"

        return await _each(sorted(sup.adapters), one)


async def _each(sysids: Sequence[int], fn: Callable[[int], Any]) -> dict[int, Any]:
    """fn(sysid) for every drone at once in one TaskGroup; results by sysid."""
    tasks = {}
    async with asyncio.TaskGroup() as tg:
        for s in sysids:
            tasks[s] = tg.create_task(fn(s))
    return {s: t.result() for s, t in tasks.items()}


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SwarmError(f"push target {text!r}: expected HOST:PORT, e.g. 127.0.0.1:14550")
    return host, int(port)
