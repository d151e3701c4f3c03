"""What the mission scripts share: their options, and a few steps over the Swarm handle.

The scripts beside this file (survey.py, revisit.py, intercept.py) import it by name
(`import _common`), so copy it along with the one you start from. The fleet itself is
droneswarm's public `Swarm` (droneswarm.swarm.swarm), the same one `droneswarm fly` uses:

    args = script_parser(__doc__).parse_args(argv)
    async with connect(args) as swarm:  # sitl fleet in-process, or --connect URLs
        build = await swarm.sup.build_now()
        plans = plan_survey(swarm.polygon_m, swarm.homes_m, swarm.origin, swarm.settings.survey)
        flown = await fly(swarm, "survey", plans.plans, build, timeout_s=600)
        print_results("survey", flown)   # one line per drone; ScriptError if one fell short
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
from collections.abc import AsyncIterator, Awaitable, Callable, Coroutine, Mapping
from pathlib import Path
from typing import Any

from droneswarm.cli.common import HelpFormatter
from droneswarm.errors import DroneswarmError
from droneswarm.missions import MissionPlan, check_plans
from droneswarm.settings import settings_from
from droneswarm.swarm.swarm import DroneOutcome, FleetSpec, Swarm
from droneswarm.world.build import WorldBuild

DroneResult = DroneOutcome  # what a drone's flight came to (completed, last_item, total)


class ScriptError(DroneswarmError):
    """A mission script could not do what it was asked (the message says which step)."""


def script_parser(doc: str | None) -> argparse.ArgumentParser:
    """The options every mission script takes."""
    p = argparse.ArgumentParser(description=(doc or "").split("\n\n")[0],
                                formatter_class=HelpFormatter)
    p.add_argument("--connect", action="append", default=[], metavar="URL",
                   help="a vehicle or router (repeatable); none: start the sitl fleet")
    p.add_argument("--scenario", type=Path, default=None, metavar="FILE",
                   help="sitl scenario JSON (none: the bundled default scenario); with "
                        "--connect it only gives the survey polygon")
    p.add_argument("--field", type=Path, default=None, metavar="FILE",
                   help="the area to cover, in lat/lon: GeoJSON polygon or QGC .plan "
                        "(overrides the scenario's field)")
    p.add_argument("--speedup", type=float, default=10.0, help="sitl sim seconds per second")
    p.add_argument("--seed", type=int, default=0, help="sitl random seed")
    p.add_argument("--base-port", type=int, default=0, metavar="P",
                   help="sitl vehicle i listens on base+i (0: free ports)")
    p.add_argument("--timeout", type=float, default=600.0, metavar="S",
                   help="wall seconds each flight phase may take")
    p.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                   help="sign every link with this key file (`droneswarm keys new FILE`); "
                        "none: the sitl fleet flies signed with a key made for the run")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="JSON settings file (droneswarm.settings.SwarmSettings)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="a setting, e.g. fusion.gate_confidence=0.99")
    return p


@contextlib.asynccontextmanager
async def connect(args: argparse.Namespace) -> AsyncIterator[Swarm]:
    """Start the whole sitl fleet of the scenario (no --connect) or use the given URLs,
    and wait until every drone is ready to plan for."""
    settings = settings_from(args.config, [
        f"sim.speedup={args.speedup}", f"sim.seed={args.seed}",
        f"sim.base_port={args.base_port}",
        *([f"signing.key_file={json.dumps(str(args.signing_key))}"] if args.signing_key else []),
        *args.overrides])
    spec = FleetSpec(sim=None if args.connect else 0, connect=tuple(args.connect),
                     scenario=args.scenario, field=args.field)
    async with Swarm(spec, settings) as swarm:
        await swarm.ready(timeout_s=settings.supervisor.discover_timeout_s)
        yield swarm


async def upload(swarm: Swarm, name: str, plans: Mapping[int, MissionPlan],
                 build: WorldBuild) -> dict[int, int]:
    """Validate (nothing leaves if a rule breaks), then upload each plan and verify it by
    download, in each drone's own frame. sysid -> number of items; ScriptError naming
    every drone whose upload failed."""
    cleared = check_plans(plans, swarm.rules(), build.world.drones)
    results = await swarm.upload(cleared, build)
    failed = [f"drone {s}: {r.error}" for s, r in sorted(results.items()) if not r.ok]
    if failed:
        raise ScriptError(f"{name}: upload failed: " + "; ".join(failed))
    return {s: r.count for s, r in results.items()}


@contextlib.asynccontextmanager
async def phase_timeout(name: str, timeout_s: float) -> AsyncIterator[None]:
    try:
        async with asyncio.timeout(timeout_s):
            yield
    except TimeoutError:
        raise ScriptError(f"{name}: missions not finished after {timeout_s:g} s") from None


async def fly(swarm: Swarm, name: str, plans: Mapping[int, MissionPlan], build: WorldBuild,
              timeout_s: float) -> dict[int, DroneOutcome]:
    """upload, then fly every drone at once, within timeout_s."""
    totals = await upload(swarm, name, plans, build)
    async with phase_timeout(name, timeout_s):
        return await swarm.fly(sorted(totals), name)


async def gather_all(name: str, step: str, jobs: Mapping[int, Awaitable[Any]]) -> dict[int, Any]:
    """Run one job per drone at once; any failure fails the step, naming every drone."""
    results = await asyncio.gather(*jobs.values(), return_exceptions=True)
    failed = [f"drone {s}: {type(r).__name__}: {r}" for s, r in zip(jobs, results, strict=True)
              if isinstance(r, BaseException)]
    if failed:
        raise ScriptError(f"{name}: {step} failed: " + "; ".join(failed))
    return dict(zip(jobs, results, strict=True))


async def run_script(name: str, body: Callable[[argparse.Namespace], Awaitable[None]],
                     args: argparse.Namespace) -> int:
    """Run a script's body: 0 when it finished, 2 with the message on a droneswarm error."""
    try:
        await body(args)
    except DroneswarmError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    return 0


def outcome_text(r: DroneOutcome) -> str:
    """How one drone's flight ended, as the scripts print it."""
    state = "completed" if r.finished else f"INCOMPLETE{': ' + r.reason if r.reason else ''}"
    return f"got to item {r.last_item + 1}/{r.total} and landed ({state})"


def print_results(name: str, results: Mapping[int, DroneOutcome]) -> None:
    """One line per drone; then ScriptError if any landed before its last item."""
    for s, r in sorted(results.items()):
        print(f"{name}: drone {s} {outcome_text(r)}")
    short = [s for s, r in sorted(results.items()) if not r.finished]
    if short:
        raise ScriptError(f"{name}: drones {short} did not complete their missions")


def main_entry(main: Callable[[list[str]], Coroutine[Any, Any, int]]) -> None:
    """`python missions/X.py ...`: run main(argv) and exit with its code."""
    sys.exit(asyncio.run(main(sys.argv[1:])))
