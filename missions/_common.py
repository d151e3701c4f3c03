"""What the mission scripts share: their options, connecting to a fleet, flying plans.

The scripts beside this file (survey.py, revisit.py, intercept.py) import it by name
(`import _common`), so copy it along with the one you start from.

    args = script_parser(__doc__).parse_args(argv)
    async with connect(args) as swarm:  # sitl fleet in-process, or --connect URLs
        build = await swarm.sup.build_now()
        plans = plan_survey(swarm.polygon_m, swarm.homes_m, swarm.origin, swarm.settings.survey)
        flown = await swarm.fly("survey", plans.plans, build, timeout_s=600)
        print_results("survey", flown)   # one line per drone; ScriptError if one fell short

Frames: GPS drones read mission positions in the world frame. A GPS-denied drone flies
global items as offsets in its own local axes, so its plans are converted with its
`world_from_local`: merged by the world build when known, else the assumed launch frame
(the scenario's start point, yaw unknown and taken as zero). The upload/fly steps follow
FlightJob in droneswarm/flight.py (whose equivalents are private methods there).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import sys
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.config import apply_overrides
from droneswarm.errors import DroneswarmError
from droneswarm.flight import LANDED_ON_GROUND, drone_frame, safety_rules
from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.events import MissionProgressEvent
from droneswarm.missions import MissionPlan, check_plans
from droneswarm.settings import SwarmSettings
from droneswarm.supervisor import SwarmSupervisor
from droneswarm.worldbuild import WorldBuild


class ScriptError(DroneswarmError):
    """A mission script could not do what it was asked (the message says which step)."""


def script_parser(doc: str | None) -> argparse.ArgumentParser:
    """The options every mission script takes."""
    p = argparse.ArgumentParser(description=(doc or "").split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", action="append", default=[], metavar="URL",
                   help="a vehicle or router (repeatable); default: start the sitl fleet")
    p.add_argument("--scenario", type=Path, default=None,
                   help="sitl scenario JSON (default: the bundled default scenario); with "
                        "--connect it only gives the survey polygon")
    p.add_argument("--speedup", type=float, default=10.0, help="sitl sim seconds per second")
    p.add_argument("--seed", type=int, default=0, help="sitl random seed")
    p.add_argument("--base-port", type=int, default=14540,
                   help="sitl vehicle i listens on base+i (0: ephemeral ports)")
    p.add_argument("--timeout", type=float, default=600.0,
                   help="wall seconds each flight phase may take")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="a setting, e.g. supervisor.worker=thread")
    return p


@dataclass(frozen=True)
class DroneResult:
    """How one drone's mission ended: `last` is the furthest item seq it reported (reached,
    or current: a lost MISSION_ITEM_REACHED is made up for by the streamed MISSION_CURRENT)
    of `total` items; it was back on the ground when this was made."""

    sysid: int
    last: int
    total: int

    @property
    def completed(self) -> bool:
        return self.total > 0 and self.last == self.total - 1


@dataclass
class Swarm:
    """A connected fleet, ready to plan for. homes_m: sysid -> (3,) world NED launch point."""

    sup: SwarmSupervisor
    settings: SwarmSettings
    sysids: list[int]
    origin: GeoOrigin
    polygon_m: np.ndarray  # (N, 2) world NED (north, east), the area to cover
    homes_m: dict[int, np.ndarray]
    gps_drones: set[int]
    launch_frames: dict[int, np.ndarray] = field(default_factory=dict)
    sim: Any = None  # sitl.fleet.SimFleet when simulated (ground truth for the printout)

    def frames(self, build: WorldBuild) -> dict[int, np.ndarray]:
        """world_from_local (4, 4) per drone: built (GPS / merged), else the launch frame."""
        out = {s: np.asarray(T) for s, T in build.world_from_local.items()}
        for s in self.sysids:
            out.setdefault(s, self.launch_frames.get(s, np.eye(4)))
        return out

    async def upload(self, name: str, plans: Mapping[int, MissionPlan],
                     build: WorldBuild) -> dict[int, int]:
        """Validate (nothing leaves if a rule breaks), then upload each plan and verify it
        by download, in each drone's own frame. Returns sysid -> number of items."""
        cleared = check_plans(plans, safety_rules(self.settings, self.polygon_m),
                              build.world.drones)
        frames = self.frames(build)

        async def one(s: int) -> int:
            adapter = self.sup.adapters[s]
            frame = None if s in self.gps_drones else drone_frame(adapter, frames[s])
            rows = cleared.upload_rows(s, frame)
            await asyncio.wait_for(adapter.upload_and_verify(rows),
                                   self.settings.fly.upload_timeout_s)
            return len(rows)

        return await gather_all(name, "upload", {s: one(s) for s in cleared.sysids})

    async def fly_one(self, sysid: int, total: int) -> DroneResult:
        """Arm, start the uploaded mission of `total` items and follow it until the drone
        is on the ground again."""
        adapter = self.sup.adapters[sysid]
        last, seen_air = -1, False
        async with adapter.events(maxsize=self.settings.adapter.queue_size) as sub:
            await adapter.arm()
            await adapter.start_mission()
            async for ev in sub:
                if isinstance(ev, MissionProgressEvent):
                    last = max(last, ev.current_seq if ev.reached_seq is None else ev.reached_seq)
                st = adapter.state
                seen_air = seen_air or st.armed or st.landed_state != LANDED_ON_GROUND
                if seen_air and not st.armed and st.landed_state == LANDED_ON_GROUND:
                    return DroneResult(sysid, last, total)
        raise ScriptError(f"drone {sysid}: adapter closed during the mission")

    async def fly(self, name: str, plans: Mapping[int, MissionPlan], build: WorldBuild,
                  timeout_s: float) -> dict[int, DroneResult]:
        """upload, then fly_one on every drone at once, within timeout_s."""
        totals = await self.upload(name, plans, build)
        async with phase_timeout(name, timeout_s):
            jobs = {s: self.fly_one(s, n) for s, n in totals.items()}
            return await gather_all(name, "flight", jobs)


@contextlib.asynccontextmanager
async def phase_timeout(name: str, timeout_s: float) -> AsyncIterator[None]:
    try:
        async with asyncio.timeout(timeout_s):
            yield
    except TimeoutError:
        raise ScriptError(f"{name}: missions not finished after {timeout_s:g} s") from None


async def gather_all(name: str, step: str, jobs: Mapping[int, Awaitable[Any]]) -> dict[int, Any]:
    """Run one job per drone at once; any failure fails the step, naming every drone."""
    results = await asyncio.gather(*jobs.values(), return_exceptions=True)
    failed = [f"drone {s}: {type(r).__name__}: {r}" for s, r in zip(jobs, results, strict=True)
              if isinstance(r, BaseException)]
    if failed:
        raise ScriptError(f"{name}: {step} failed: " + "; ".join(failed))
    return dict(zip(jobs, results, strict=True))


def _settings(args: argparse.Namespace) -> SwarmSettings:
    return apply_overrides(SwarmSettings(), args.overrides)


@contextlib.asynccontextmanager
async def connect(args: argparse.Namespace) -> AsyncIterator[Swarm]:
    """Start the sitl fleet (no --connect) or use the given URLs, bring up a supervisor,
    and wait until every drone has a pose, a home and (GPS drones) a known frame."""
    settings = _settings(args)
    scenario: Any = None
    if args.scenario is not None or not args.connect:
        from sitl.scenario import default_scenario_path, load_scenario

        scenario = await asyncio.to_thread(load_scenario,
                                           args.scenario or default_scenario_path())
        settings = dataclasses.replace(settings, survey=dataclasses.replace(
            settings.survey, alt_m=scenario.survey.altitude_m,
            speed_mps=scenario.survey.speed_mps))
    async with contextlib.AsyncExitStack() as stack:
        sim = None
        urls = list(args.connect)
        launch: dict[int, np.ndarray] = {}
        if not urls:
            from sitl.fleet import SimFleet

            sim = await stack.enter_async_context(SimFleet(
                scenario, speedup=args.speedup, seed=args.seed, base_port=args.base_port))
            urls = sim.urls
            for v in scenario.vehicles:  # where the crew put it; its yaw is unknown
                launch[v.sysid] = np.eye(4)
                launch[v.sysid][:3, 3] = v.start_ned_m
        sup = await stack.enter_async_context(SwarmSupervisor(
            urls, settings, origin=scenario.origin.geo() if scenario is not None else None,
            expected_sysids=sim.sysids if sim is not None else None))
        sysids = await sup.wait_for_drones(len(sim.sysids) if sim is not None else len(urls))
        await _wait_ready(sup, sysids)
        build = await sup.build_now()
        gps = {s for s in sysids if s in build.world_from_local}
        swarm = Swarm(sup, settings, sysids, sup.origin or GeoOrigin(0.0, 0.0, 0.0),
                      np.zeros((0, 2)), {}, gps, launch, sim)
        frames = swarm.frames(build)
        swarm.homes_m = {s: frames[s][:3, 3].copy() for s in sysids}
        if scenario is not None:
            swarm.polygon_m = np.array(scenario.survey.polygon_ned_m, dtype=float)
        else:  # real vehicles without a scenario: a 60 m field beside the first drone
            h = swarm.homes_m[sysids[0]]
            swarm.polygon_m = np.array([[h[0] + 5, h[1]], [h[0] + 65, h[1]],
                                        [h[0] + 65, h[1] + 60], [h[0] + 5, h[1] + 60]])
        yield swarm


async def _wait_ready(sup: SwarmSupervisor, sysids: list[int]) -> None:
    """Every drone has a pose and a home; GPS drones enough GPS/odometry pairs for a frame."""
    need = sup.settings.world.gps_min_samples

    def ready(s: int) -> bool:
        rec, a = sup.records.get(s), sup.adapters[s]
        return (rec is not None and rec.last_pose is not None and a.home_global is not None
                and (a.state.gps_fix_type < 3 or len(rec.gps_offsets_m) >= need))

    async def one(s: int) -> None:
        await sup.adapters[s].wait_for(lambda _st: ready(s), timeout_s=timeout)

    timeout = sup.settings.supervisor.discover_timeout_s
    try:
        await asyncio.gather(*(one(s) for s in sysids))
    except TimeoutError:
        late = [s for s in sysids if not ready(s)]
        raise ScriptError(f"drones {late} did not report pose, home and GPS within "
                          f"{timeout:g} s") from None


async def run_script(name: str, body: Callable[[argparse.Namespace], Awaitable[None]],
                     args: argparse.Namespace) -> int:
    """Run a script's body: 0 when it finished, 2 with the message on a droneswarm error."""
    try:
        await body(args)
    except DroneswarmError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    return 0


def print_results(name: str, results: Mapping[int, DroneResult]) -> None:
    """One line per drone; then ScriptError if any landed before its last item."""
    for s, r in sorted(results.items()):
        state = "completed" if r.completed else "INCOMPLETE"
        print(f"{name}: drone {s} got to item {r.last + 1}/{r.total} and landed ({state})")
    short = [s for s, r in sorted(results.items()) if not r.completed]
    if short:
        raise ScriptError(f"{name}: drones {short} landed before their last mission item")


def main_entry(main: Callable[[list[str]], Coroutine[Any, Any, int]]) -> None:
    """`python missions/X.py ...`: run main(argv) and exit with its code."""
    sys.exit(asyncio.run(main(sys.argv[1:])))
