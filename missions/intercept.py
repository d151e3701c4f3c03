"""Intercept the moving targets: fly each to where its assigned target will be.

    python missions/intercept.py                    # the bundled sitl fleet, default scenario
    python missions/intercept.py --scenario sitl/scenarios/tiny.json --speedup 20

When the world model tracks no target yet, the drones fly the survey to look for one,
and are re-tasked the moment a track is good enough (velocity sigma under
--track-sigma-mps). plan_intercept pairs drones with targets (linear_sum_assignment on
the time to intercept) and sends each to its target's predicted position, to loiter
there and return home; drones not chasing anything finish their survey. Plans are
validated, uploaded (verified by download) and flown. With the sitl fleet it prints how
far the true target was when each drone arrived.
Exit code 0 on success, 2 with a message on a droneswarm error.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
from collections.abc import AsyncGenerator
from typing import Any, cast

import _common
import numpy as np

from droneswarm.missions import InterceptConfig, plan_intercept, plan_survey
from droneswarm.swarm.swarm import Swarm
from droneswarm.world import WorldModel
from droneswarm.world.build import WorldBuild


def tracked(world: WorldModel, now_us: int, args: argparse.Namespace) -> bool:
    """Some target was seen in the last --track-max-age-s (vehicle time) and its velocity
    is known to --track-sigma-mps (1-sigma, worst axis)."""
    return any(now_us - t.time_us <= args.track_max_age_s * 1e6
               and float(np.sqrt(np.diag(t.cov)[3:].max())) <= args.track_sigma_mps
               for t in world.targets.values())


async def intercept(args: argparse.Namespace) -> None:
    async with _common.connect(args) as swarm:
        build = await swarm.sup.build_now()
        flights: dict[int, asyncio.Task[_common.DroneResult]] = {}
        lead_us = 0
        try:
            async with _common.phase_timeout("intercept", args.timeout):
                if not tracked(build.world, vehicle_time_us(swarm), args):
                    print("intercept: no target tracked yet: surveying to find one")
                    survey = plan_survey(swarm.polygon_m, swarm.homes_m, swarm.origin,
                                         swarm.settings.survey)
                    t0_us = vehicle_time_us(swarm)
                    totals = await _common.upload(swarm, "survey", survey.plans, build)
                    lead_us = vehicle_time_us(swarm) - t0_us  # what an upload takes
                    flights = {s: asyncio.create_task(swarm.fly_one(s, "survey"))
                               for s, n in totals.items()}
                    build = await wait_for_track(args, swarm, flights)
                results = await chase(args, swarm, build, flights, lead_us)
        finally:  # on error: stop following the drones (their missions carry on)
            for t in flights.values():
                t.cancel()
            await asyncio.gather(*flights.values(), return_exceptions=True)
        _common.print_results("intercept", results)


async def wait_for_track(args: argparse.Namespace, swarm: Swarm,
                         flights: dict[int, asyncio.Task[_common.DroneResult]]) -> WorldBuild:
    """The first world build with a target good enough to chase while the survey flies;
    once the survey is over, the last build if it tracks any target at all."""
    worlds = cast(AsyncGenerator[WorldModel, None], swarm.sup.world())
    async with contextlib.aclosing(worlds):
        async for world in worlds:
            now_us = vehicle_time_us(swarm)
            if tracked(world, now_us, args):
                return swarm.sup.latest or await swarm.sup.build_now()
            if all(t.done() for t in flights.values()):
                break
    build = await swarm.sup.build_now()
    if not build.world.targets:
        raise _common.ScriptError("survey done and no target seen: nothing to intercept")
    print(f"intercept: warning: survey done without a fresh track "
          f"({_newest(build.world, vehicle_time_us(swarm))}; world builds lag the vehicles, "
          "by many sim seconds at a high --speedup): chasing the last known one")
    return build


async def chase(args: argparse.Namespace, swarm: Swarm, build: WorldBuild,
                flights: dict[int, asyncio.Task[_common.DroneResult]], lead_us: int,
                ) -> dict[int, _common.DroneResult]:
    """Plan and fly the intercept with the airborne drones (else all, from the ground);
    the others finish their survey. Returns the chasers' results.

    Targets are predicted from now (vehicle time) plus lead_us, the time the upload will
    take, not from the world model's time: that may be a build interval old. But never
    further than --track-max-age-s past the newest sighting: constant velocity is only
    a short-term guess (a target on a loop turns)."""
    newest_us = max(t.time_us for t in build.world.targets.values())
    plan_us = min(vehicle_time_us(swarm) + lead_us,
                  newest_us + int(args.track_max_age_s * 1e6))
    world = dataclasses.replace(build.world, time_us=plan_us)
    usable = {s: d for s, d in world.drones.items()
              if not d.faulty and d.link_ok and d.frame_known}
    airborne = {s: d for s, d in usable.items() if s in flights and not flights[s].done()}
    cfg = InterceptConfig(takeoff=not airborne, alt_m=swarm.settings.survey.alt_m,
                          speed_mps=args.intercept_speed)
    plan = plan_intercept(world, cfg, drones=airborne or usable, homes_m=swarm.homes_m)
    for s, tid in sorted(plan.assignment.items()):
        aim = plan.aim_m[s]
        print(f"intercept: drone {s} -> target {tid} at ({aim[0]:.1f}, {aim[1]:.1f}) m "
              f"in {plan.time_s[s]:.1f} s")
        if swarm.fleet is not None:
            tg = world.targets[tid]
            true_m = swarm.fleet.truth.target_position_m(tid, tg.time_us)
            age_s = (vehicle_time_us(swarm) - tg.time_us) / 1e6
            off_m = np.linalg.norm(tg.position_m[:2] - true_m[:2])
            print(f"intercept:   target {tid} last seen {age_s:.1f} s ago, {off_m:.2f} m off "
                  f"the truth then; predicted {(world.time_us - tg.time_us) / 1e6:.1f} s on")
        if s in flights:  # re-tasked: stop following its survey
            flights[s].cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await flights.pop(s)
    start_us = swarm.fleet.sim_time_us if swarm.fleet is not None else 0
    totals = await _common.upload(swarm, "intercept", plan.plans, build)
    chasing = {s: swarm.fly_one(s, "intercept") for s in totals}
    done = await _common.gather_all("intercept", "flight", {**chasing, **flights})
    _common.print_results("survey", {s: r for s, r in done.items() if s in flights})
    for s, tid in sorted(plan.assignment.items()):
        if swarm.fleet is not None:
            print(f"intercept: drone {s} {_arrival(swarm.fleet, s, tid, plan.aim_m[s], start_us)}")
    return {s: r for s, r in done.items() if s in chasing}


def _newest(world: WorldModel, now_us: int) -> str:
    if not world.targets:
        return "none seen"
    age_s = min(now_us - t.time_us for t in world.targets.values()) / 1e6
    return f"the newest track is {age_s:.1f} s old"


def vehicle_time_us(swarm: Swarm) -> int:
    """The latest vehicle time seen (the clock world models and tracks are stamped in)."""
    return max(a.state.time_boot_us for a in swarm.sup.adapters.values())


def _arrival(sim: Any, sysid: int, target_id: int, aim_m: np.ndarray, since_us: int,
             radius_m: float = 2.0) -> str:
    """From ground truth: how far the target was (horizontally) when the drone first came
    within radius_m of its aim point after since_us."""
    t_us, pos_m = sim.truth.trajectory(sysid)
    near = np.flatnonzero((t_us >= since_us)
                          & (np.linalg.norm(pos_m[:, :2] - aim_m[:2], axis=1) <= radius_m))
    if not near.size:
        return f"never came within {radius_m:g} m of its aim point"
    k = int(near[0])
    target_m = sim.truth.target_position_m(target_id, int(t_us[k]))
    miss_m = float(np.linalg.norm(pos_m[k, :2] - target_m[:2]))
    return f"arrived {miss_m:.2f} m from target {target_id} (true, horizontal)"


async def main(argv: list[str] | None = None) -> int:
    parser = _common.script_parser(__doc__)
    parser.add_argument("--intercept-speed", type=float,
                        default=InterceptConfig.speed_mps, help="m/s towards the target")
    parser.add_argument("--track-sigma-mps", type=float, default=1.0,
                        help="chase once a target's velocity is known this well (1-sigma)")
    parser.add_argument("--track-max-age-s", type=float, default=10.0,
                        help="chase only a target seen this recently (vehicle time)")
    return await _common.run_script("intercept", intercept, parser.parse_args(argv))


if __name__ == "__main__":
    _common.main_entry(main)
