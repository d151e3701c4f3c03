"""Intercept the moving targets: chase each with a drone, re-aimed on every world version.

    python missions/intercept.py                    # the bundled sitl fleet, default scenario
    python missions/intercept.py --scenario sitl/scenarios/tiny.json --speedup 20

When the world model tracks no target yet, the drones fly the survey to look for one,
and are re-tasked the moment a track is good enough (seen in the last --track-max-age-s,
velocity sigma under --track-sigma-mps). plan_intercept pairs drones with targets
(linear_sum_assignment on the time to intercept) among the drones whose trust the fusion
has established (droneswarm.missions.chaser: enough contributions accepted against the
other sources, no trust test even close to significant; a drone with a confidently wrong
camera sees targets too, and is quarantined only later) and, of those, the ones whose own
position in the world is known well against the arrival radius
(droneswarm.missions.own_frame: 3 sigma of the frame within a quarter of
--intercept-radius-m, i.e. GPS drones; else the GPS-denied ones by the sigma of their
merged frame, never one whose 3 sigma reaches the radius); drones not chasing anything
finish their survey. Each chaser (taking off first if it is on the ground) is then flown in
guided mode: every --reaim-period-s of vehicle time droneswarm.missions.pursuit looks at the
latest world model, aims it where the target will be and sends a DO_REPOSITION when the
aim moved (each point checked against the run's rules first, and converted to the
chaser's own frame with the build's latest frame of it), until it arrives, follows the
target for --hold-s (aimed at it led by its velocity times --hold-lead-s, re-aimed every
0.25 m) and returns home. A command does not hold up the loop: a newer aim replaces one
whose ACK is --ack-wait-s overdue (a lost ACK is retried for seconds of wall time, tens of
vehicle seconds at a sim speed-up). A chaser that finds no target where a stale
track put it climbs to the camera's search altitude and flies a search spiral around that
point until it sees it again (droneswarm.missions.pursuit.search_geometry: the altitude
and ring spacing from the camera's field of view and range). A chaser quarantined by the
fusion before it arrives (its own sightings no longer count) gives up and hands its target
to a landed drone, established ones first. Before any drone's trust is established, only
the best tested one may chase (the fallback of droneswarm.missions.chaser ranks them).

Arrival is the mission's own decision: the first instant its estimate (the drone's
latest position, the world model's track predicted to now) puts the drone within
--arrive-m of the target on a track at most --fresh-s old, and that distance plus
--frame-k-sigma times the chaser's frame sigma within --intercept-radius-m (a merged
frame that alone could put it more than 3 m off never says it arrived), within
--chase-budget-s of vehicle time. With the sitl fleet the script then scores it against
ground truth: the true horizontal distance between drone and target at that instant (and
the median and largest distance while it followed the target for --hold-s).

Exit code 0 when every chaser arrived (and, with ground truth, was within
--intercept-radius-m of its true target when it said so); 2 with a message naming the
drone and the reason otherwise, or on any droneswarm error.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
from collections.abc import AsyncGenerator, Callable
from dataclasses import dataclass
from typing import Any, cast

import _common
import numpy as np

from droneswarm.errors import DroneswarmError
from droneswarm.mavlink.commands import CommandAck
from droneswarm.mavlink.enums import MAV_LANDED_STATE_ON_GROUND as LANDED_ON_GROUND
from droneswarm.missions import (
    InterceptConfig,
    MissionValidationError,
    plan_intercept,
    plan_survey,
)
from droneswarm.missions.chaser import ChaserChoice, ChaserTrustConfig, choose_chasers
from droneswarm.missions.own_frame import FrameRule, own_frame, own_frames, rank_chasers
from droneswarm.missions.pursuit import (
    Pursuit,
    PursuitConfig,
    SearchGeometry,
    inside_fence_m,
    search_geometry,
)
from droneswarm.swarm.swarm import DroneOutcome, Swarm
from droneswarm.world import WorldModel
from droneswarm.world.build import WorldBuild


@dataclass(frozen=True)
class Chase:
    """How one drone's chase went, in vehicle time (us)."""

    sysid: int
    target_id: int
    start_us: int
    arrived_us: int | None  # when the mission declared arrival; None: it did not
    estimate_m: float  # estimated distance then (else the closest estimate)
    commands: int  # DO_REPOSITIONs the vehicle accepted
    refused: int  # ... it refused or did not answer
    outcome: DroneOutcome  # back on the ground?
    stopped: str = ""  # why the chase was given up early, if it was
    frame_sigma_m: float = 0.0  # its own frame's sigma at arrival (else at the closest)
    frame_blocked: int = 0  # steps within --arrive-m refused as arrival by its frame sigma
    replaced: int = 0  # commands given up unanswered for a newer aim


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
        try:
            async with _common.phase_timeout("intercept", args.timeout):
                if not tracked(build.world, vehicle_time_us(swarm), args):
                    print("intercept: no target tracked yet: surveying to find one")
                    survey = plan_survey(swarm.polygon_m, swarm.homes_m, swarm.origin,
                                         swarm.settings.survey)
                    totals = await _common.upload(swarm, "survey", survey.plans, build)
                    flights = {s: asyncio.create_task(swarm.fly_one(s, "survey"))
                               for s in totals}
                    build = await wait_for_track(args, swarm, flights)
                    build = await wait_for_chaser(args, swarm, build, flights)
                chains = await chase(args, swarm, build, flights)
        finally:  # on error: stop following the drones (their missions carry on)
            for t in flights.values():
                t.cancel()
            await asyncio.gather(*flights.values(), return_exceptions=True)
        judge(swarm, chains, args)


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
        raise _common.ScriptError(f"survey done and no target seen: nothing to intercept "
                                  f"({survey_report(swarm, flights)})")
    print(f"intercept: warning: survey done without a fresh track "
          f"({_newest(build.world, vehicle_time_us(swarm))}): chasing the last known one")
    return build


def _candidates(build: WorldBuild) -> dict[int, Any]:
    """The drones a chaser is chosen from: not quarantined, linked, framed."""
    return {s: d for s, d in build.world.drones.items()
            if not d.faulty and d.link_ok and d.frame_known}


def _quiet(_line: str) -> None:
    pass


async def wait_for_chaser(args: argparse.Namespace, swarm: Swarm, build: WorldBuild,
                          flights: dict[int, asyncio.Task[_common.DroneResult]]) -> WorldBuild:
    """`build` if a drone may chase in it; else, while the survey flies, the first later
    build with a tracked target and a drone that may (early in a flight no drone's trust
    or frame is established yet: giving up at the first track ended runs whose drones
    qualified seconds later); once the survey is over, the latest build (chase() then
    says why nobody may)."""
    if chasers(args, build, _candidates(build), say=_quiet) or not flights:
        return build
    print("intercept: no drone may chase yet (trust and frames build up as the drones fly): "
          "surveying on until one may")
    worlds = cast(AsyncGenerator[WorldModel, None], swarm.sup.world())
    async with contextlib.aclosing(worlds):
        async for world in worlds:
            latest = swarm.sup.latest
            if (latest is not None and tracked(world, vehicle_time_us(swarm), args)
                    and chasers(args, latest, _candidates(latest), say=_quiet)):
                return latest
            if all(t.done() for t in flights.values()):
                break
    return await swarm.sup.build_now()


async def chase(args: argparse.Namespace, swarm: Swarm, build: WorldBuild,
                flights: dict[int, asyncio.Task[_common.DroneResult]],
                ) -> dict[int, list[Chase]]:
    """Pair drones with targets (the airborne ones, else all from the ground), pursue each
    target with its drone while the others finish their survey; the chases, by sysid."""
    newest_us = max(t.time_us for t in build.world.targets.values())
    plan_us = min(vehicle_time_us(swarm), newest_us + int(args.max_predict_s * 1e6))
    world = dataclasses.replace(build.world, time_us=plan_us)  # predicted no further
    usable = _candidates(build)
    usable = {s: usable[s] for s in chasers(args, build, usable)}
    if not usable:
        raise _common.ScriptError("no drone may chase: none is trusted with a frame known "
                                  "well enough to arrive within "
                                  f"{args.intercept_radius_m:g} m")
    airborne = {s: d for s, d in usable.items() if s in flights and not flights[s].done()}
    cfg = InterceptConfig(takeoff=not airborne, alt_m=swarm.settings.survey.alt_m,
                          speed_mps=args.intercept_speed)
    plan = plan_intercept(world, cfg, drones=airborne or usable, homes_m=swarm.homes_m)
    geo = search_pattern(args, swarm)
    pcfg = PursuitConfig(speed_mps=args.intercept_speed, lead_s=args.lead_s,
                         max_predict_s=args.max_predict_s, arrive_m=args.arrive_m,
                         fresh_s=args.fresh_s, search_spacing_m=geo.spacing_m,
                         search_radius_m=args.search_radius_m, hold_lead_s=args.hold_lead_s,
                         frame=frame_rule(args))
    jobs = {}
    for s, tid in sorted(plan.assignment.items()):
        tg = world.targets[tid]
        print(f"intercept: drone {s} -> target {tid}, {plan.time_s[s]:.1f} s away; track "
              f"{(vehicle_time_us(swarm) - tg.time_us) / 1e6:.1f} s old"
              + (f", {_off_truth(swarm, tid, tg):.2f} m off the truth then"
                 if swarm.fleet is not None else ""))
        if s in flights:  # re-tasked: stop following its survey
            flights[s].cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await flights.pop(s)
        jobs[s] = chase_target(args, swarm, s, tid, pcfg, geo, s in airborne, flights,
                               busy=set(plan.assignment))
    done = await _common.gather_all("intercept", "flight", {**jobs, **flights})
    _common.print_results("survey", {s: r for s, r in done.items() if s in flights})
    return {s: r for s, r in done.items() if s in jobs}


def trusted(args: argparse.Namespace, build: WorldBuild, candidates: dict[int, Any],
            say: Callable[[str], None] = print) -> ChaserChoice:
    """The candidates allowed to chase (droneswarm.missions.chaser), saying which were
    left out and why."""
    choice = choose_chasers(build.world.drones, candidates, build.accepted, build.rejected,
                            ChaserTrustConfig(min_accepted=args.chaser_min_accepted))
    for s, st in sorted(choice.standings.items()):
        if s not in choice.allowed:
            say(f"intercept: drone {s} may not chase: {st.reason}")
    if not choice.established and choice.allowed:
        say(f"intercept: warning: no drone's trust is established yet: chasing with the "
            f"best standing ({', '.join(map(str, choice.allowed))})")
    return choice


def chasers(args: argparse.Namespace, build: WorldBuild, candidates: dict[int, Any],
            say: Callable[[str], None] = print) -> tuple[int, ...]:
    """The candidates that may chase, best first: trusted (trusted), then by their own
    frame (precise_first). Before any drone's trust is established only the first of
    them may: left a choice, the planner takes the nearest, and in 10 of 20 default-scenario
    runs that was drone 2, the confidently wrong camera, whose own sightings make the track
    it then chases (the one miss of the 20, 3.64 m); in 7 of the 10 drone 1 ranked above
    it."""
    choice = trusted(args, build, candidates, say)
    ranked = precise_first(args, build, choice.allowed, say)
    if not choice.established and len(ranked) > 1:
        say(f"intercept: only the best tested may chase before any trust is established: "
            f"drone {ranked[0]} (not {', '.join(map(str, ranked[1:]))})")
        return ranked[:1]
    return ranked


def frame_rule(args: argparse.Namespace) -> FrameRule:
    return FrameRule(radius_m=args.intercept_radius_m, k_sigma=args.frame_k_sigma,
                     frame_share=args.frame_share)


def precise_first(args: argparse.Namespace, build: WorldBuild, allowed: tuple[int, ...],
                  say: Callable[[str], None] = print) -> tuple[int, ...]:
    """The allowed chasers whose own frame is precise (droneswarm.missions.own_frame),
    else the able ones by frame sigma, saying which were left out and why."""
    rank = rank_chasers(allowed, {s: f.sigma_m for s, f in own_frames(build).items()},
                        frame_rule(args))
    for s, why in sorted(rank.left_out.items()):
        say(f"intercept: drone {s} may not chase: {why}")
    if rank.chasers and not rank.precise:
        say(f"intercept: warning: no chaser's frame is precise: chasing with the best "
            f"known ({', '.join(f'{s}: sigma {rank.sigma_m[s]:.2f} m' for s in rank.chasers)})")
    return rank.chasers


def search_pattern(args: argparse.Namespace, swarm: Swarm) -> SearchGeometry:
    """The search altitude and ring spacing from the camera (sitl: the scenario's first
    vehicle's camera; else --camera-*), printed."""
    hfov, (w_px, h_px), rng_m = args.camera_hfov_deg, args.camera_size_px, args.camera_range_m
    if swarm.fleet is not None and hfov is None:
        cam = swarm.fleet.scenario.vehicles[0].camera
        hfov, w_px, h_px, rng_m = cam.hfov_deg, cam.width_px, cam.height_px, cam.range_m
    lo_m, hi_m = swarm.settings.survey.alt_m, swarm.rules().max_alt_m
    if args.search_alt_m is not None:
        lo_m = hi_m = args.search_alt_m
    geo = search_geometry(70.0 if hfov is None else hfov, w_px, h_px, rng_m,
                          speed_mps=args.intercept_speed,
                          target_speed_mps=args.target_max_speed_mps,
                          max_alt_m=hi_m, min_alt_m=lo_m)
    print(f"intercept: search pattern: {geo.alt_m:.1f} m up, footprint "
          f"{2 * geo.half_width_m:.0f} x {2 * geo.half_height_m:.0f} m, rings "
          f"{geo.spacing_m:.1f} m apart out to {args.search_radius_m:g} m (they outgrow a "
          f"{args.target_max_speed_mps:g} m/s target out to {geo.outrun_radius_m:.0f} m)")
    return geo


async def chase_target(args: argparse.Namespace, swarm: Swarm, sysid: int, target_id: int,
                       pcfg: PursuitConfig, geo: SearchGeometry, airborne: bool,
                       flights: dict[int, asyncio.Task[_common.DroneResult]],
                       busy: set[int]) -> list[Chase]:
    """Pursue target_id with sysid; when the chaser is quarantined before it arrives,
    hand the target to a landed drone that is not (taking off; established ones first, and
    waiting for a surveying drone to land when none is free), and so on. The chases, in
    order."""
    alt_m = swarm.settings.survey.alt_m

    def pursuit(s: int) -> Pursuit:
        home_z_m = swarm.homes_m[s][2]
        return Pursuit(s, target_id, home_z_m - alt_m, pcfg, search_z_m=home_z_m - geo.alt_m)

    chases = [await pursue(args, swarm, pursuit(sysid), airborne)]
    while chases[-1].stopped and chases[-1].arrived_us is None:
        build = swarm.sup.latest or await swarm.sup.build_now()
        free = {d: e for d, e in build.world.drones.items()
                if d not in busy and not e.faulty and e.link_ok and e.frame_known
                and (d not in flights or flights[d].done())}
        allowed = chasers(args, build, free)
        flying = [t for d, t in flights.items() if d not in busy and not t.done()]
        if not allowed and flying:  # none free yet: wait for a survey drone to land
            await asyncio.wait(flying, return_when=asyncio.FIRST_COMPLETED)
            continue
        if not allowed:
            break
        nxt = allowed[0]
        busy.add(nxt)
        print(f"intercept: drone {nxt} takes target {target_id} over from drone "
              f"{chases[-1].sysid}")
        chases.append(await pursue(args, swarm, pursuit(nxt), airborne=False))
    return chases


async def pursue(args: argparse.Namespace, swarm: Swarm, pursuit: Pursuit,
                 airborne: bool) -> Chase:
    """Take off if needed, then every --reaim-period-s of vehicle time (the fleet's newest
    clock, checked on each of the chaser's events) look at the latest world model and
    re-aim, until arrived and followed for --hold-s (or --chase-budget-s is spent); then
    return home and land. The loop runs on the vehicle's clock, not on
    new world versions: with the other drones landed those may come seconds apart."""
    s = pursuit.sysid
    a = swarm.sup.adapters[s]
    if not airborne:  # hold first: a vehicle that finished a mission disarms when armed
        await a.hold()
        await a.arm()
        await a.takeoff(swarm.settings.survey.alt_m)
        await a.wait_for(lambda st: st.armed and st.landed_state != LANDED_ON_GROUND,
                         timeout_s=swarm.settings.fly.takeoff_grace_s)
    # the fleet's clock: a landed drone's own time_boot_us can be long stale (its timed
    # messages pause on the ground) until its first timed message after take-off
    start_us = now_us = vehicle_time_us(swarm)
    best_m, stopped, searching, sigma_m, blocked = float("inf"), "", False, 0.0, 0
    tick_us = int(args.reaim_period_s * 1e6)
    sender = LatestAim(swarm, s, args.intercept_speed, int(args.ack_wait_s * 1e6))
    try:
        while True:  # one step per --reaim-period-s of the chaser's own clock
            await a.wait_for(lambda _st, t=now_us: vehicle_time_us(swarm) >= t + tick_us,
                             timeout_s=swarm.settings.fly.link_lost_replan_s)
            now_us = vehicle_time_us(swarm)
            sender.collect()
            build = swarm.sup.latest
            if build is None:
                continue
            me = build.world.drones.get(s)
            if me is not None and me.faulty:  # its own sightings no longer count: give up
                why = me.fault_evidence.split(";")[0]
                stopped = f"drone {s} was quarantined during the chase ({why})"
                break
            own = own_frame(build, s)  # this chaser's only: every re-aim tick
            sig = float("inf") if own is None else own.sigma_m
            step = pursuit.step(build.world, now_us, drone_world_m(swarm, build, s), sig)
            if step is not None:
                if pursuit.arrived_us is None and step.aim.distance_m < best_m:
                    best_m, sigma_m = step.aim.distance_m, sig
                blocked += step.frame_blocked
                if step.searching and not searching:
                    print(f"intercept: drone {s}: target {pursuit.target_id} not where its "
                          f"{step.aim.track_age_s:.0f} s old track puts it: searching around")
                searching = step.searching
                if step.send and sender.send(step.aim.aim_m, build, now_us):
                    pursuit.mark_sent(step, now_us)
                if step.arrived and not step.holding:  # the first arrived step
                    best_m, sigma_m = step.aim.distance_m, sig
                    print(f"intercept: drone {s} over target {pursuit.target_id} by its "
                          f"estimate ({best_m:.2f} m, its frame sigma {sig:.2f} m) after "
                          f"{(now_us - start_us) / 1e6:.1f} s")
            arrived_us = pursuit.arrived_us
            if arrived_us is not None and now_us - arrived_us >= args.hold_s * 1e6:
                break
            if arrived_us is None and now_us - start_us >= args.chase_budget_s * 1e6:
                break
    finally:
        await sender.aclose()
    outcome = await go_home(swarm, s)
    return Chase(s, pursuit.target_id, start_us, pursuit.arrived_us, best_m, sender.accepted,
                 sender.refused, outcome, stopped, sigma_m, blocked, sender.replaced)


class LatestAim:
    """A chaser's DO_REPOSITIONs, sent without holding up its re-aim loop.

    One command in flight at a time. A new aim waits while the one in flight is younger
    than ack_wait_us of vehicle time (its ACK is due), and replaces it once older: a lost
    COMMAND_ACK is retried for seconds of wall time (tens of vehicle seconds at a sim
    speed-up), during which the target would have moved on. Counts what the vehicle
    accepted, refused (said, and the loop carries on) and what was replaced unanswered;
    an aim outside the run's rules (MissionValidationError) is raised from collect().
    """

    def __init__(self, swarm: Swarm, sysid: int, speed_mps: float, ack_wait_us: int) -> None:
        self.swarm, self.sysid, self.speed_mps = swarm, sysid, speed_mps
        self.ack_wait_us = ack_wait_us
        self.task: asyncio.Task[CommandAck] | None = None
        self.sent_us = 0
        self.accepted = self.refused = self.replaced = 0

    def collect(self) -> None:
        """Count the command in flight if it has finished."""
        t = self.task
        if t is None or not t.done():
            return
        self.task = None
        if t.cancelled():
            return
        exc = t.exception()
        if exc is None:
            self.accepted += 1
        elif isinstance(exc, DroneswarmError) and not isinstance(exc, MissionValidationError):
            self.refused += 1  # refused or unanswered: say, carry on
            print(f"intercept: drone {self.sysid}: re-aim not accepted ({exc})")
        else:  # outside the rules (MissionValidationError) or a bug: stop the run
            raise exc

    def send(self, aim_m: np.ndarray, build: WorldBuild, now_us: int) -> bool:
        """Send aim_m (3,) world NED (kept inside the fence); False: the command in flight
        is still due its answer, try again next step."""
        self.collect()
        if self.task is not None:
            if now_us - self.sent_us < self.ack_wait_us:
                return False
            self.task.cancel()
            self.replaced += 1
        fence = self.swarm.rules().geofence_ned_m
        point_m = aim_m if fence is None else inside_fence_m(aim_m, fence)
        self.task = asyncio.create_task(
            self.swarm.reposition(self.sysid, point_m, build, self.speed_mps))
        self.sent_us = now_us
        return True

    async def aclose(self) -> None:
        """Give up the command in flight (the chaser is sent home next) and count it."""
        if self.task is not None and not self.task.done():
            self.task.cancel()
            self.replaced += 1
        if self.task is not None:
            with contextlib.suppress(asyncio.CancelledError, DroneswarmError):
                await self.task
            self.task = None


async def go_home(swarm: Swarm, sysid: int) -> DroneOutcome:
    """Return to launch and follow the drone until it is down (Swarm.until_landed)."""
    try:
        await swarm.sup.adapters[sysid].return_to_launch()
    except DroneswarmError as exc:
        return DroneOutcome(sysid, False, -1, 0, f"return home: {type(exc).__name__}: {exc}")
    why = await swarm.until_landed(sysid)
    return DroneOutcome(sysid, not why, 0, 1, f"return home: {why}" if why else "")


def drone_world_m(swarm: Swarm, build: WorldBuild, sysid: int) -> np.ndarray:
    """(3,) the drone's latest reported position, in the world frame of build."""
    t = swarm.frames(build)[sysid]
    local = np.asarray(swarm.sup.adapters[sysid].state.position_ned_m, dtype=float)
    return np.asarray(t[:3, :3] @ local + t[:3, 3])


def judge(swarm: Swarm, chains: dict[int, list[Chase]], args: argparse.Namespace) -> None:
    """Print each chase (scored against ground truth with the sitl fleet); ScriptError
    naming every target that was not intercepted, and why (a chaser that handed its
    target over is reported, and counts only if no successor intercepted it)."""
    failed = []
    for chain in (chains[s] for s in sorted(chains)):
        reasons = [_judge_one(swarm, c, args) for c in chain]
        if reasons[-1]:  # the target's fate is its last chaser's
            failed.extend(r for r in reasons if r)
    if failed:
        raise _common.ScriptError("intercept failed: " + "; ".join(failed))


def _judge_one(swarm: Swarm, c: Chase, args: argparse.Namespace) -> str:
    """Print one chase; why it did not intercept ("" when it did)."""
    s = c.sysid
    home = "back on the ground" if c.outcome.completed else f"NOT home: {c.outcome.reason}"
    print(f"intercept: drone {s}: {c.commands} re-aims accepted, {c.refused} not; {home}"
          + (f" ({c.replaced} replaced unanswered by a newer aim)" if c.replaced else ""))
    if c.arrived_us is None:
        framed = (f"; {c.frame_blocked} steps within {args.arrive_m:g} m refused as arrival: "
                  f"its frame sigma {c.frame_sigma_m:.2f} m" if c.frame_blocked else "")
        return (f"{c.stopped}, before it reached target {c.target_id}" if c.stopped
                else f"drone {s} did not reach target {c.target_id} within "
                f"{args.chase_budget_s:g} s (closest estimate {c.estimate_m:.1f} m{framed})")
    if swarm.fleet is not None:
        at_m, median_m, worst_m = score(swarm.fleet, s, c.target_id, c.arrived_us, args.hold_s)
        print(f"intercept: drone {s} arrived {at_m:.2f} m from target {c.target_id} "
              f"(true, horizontal, when it said so); following it for {args.hold_s:g} s: "
              f"median {median_m:.2f} m, max {worst_m:.2f} m")
        if at_m > args.intercept_radius_m:
            return (f"drone {s} said it was over target {c.target_id}, but the truth was "
                    f"{at_m:.2f} m away (more than {args.intercept_radius_m:g} m)")
    if not c.outcome.completed:
        return f"drone {s}: {c.outcome.reason}"
    return ""


def score(sim: Any, sysid: int, target_id: int, arrived_us: int, hold_s: float,
          ) -> tuple[float, float, float]:
    """From ground truth: the horizontal distance drone-target at the trajectory sample
    nearest arrived_us, and the median and largest over the hold_s after it (m)."""
    t_us, pos_m = sim.truth.trajectory(sysid)
    if not len(t_us):
        raise _common.ScriptError(f"no ground-truth trajectory for drone {sysid}")
    target_m = np.array([sim.truth.target_position_m(target_id, int(t)) for t in t_us])
    dist = np.linalg.norm(pos_m[:, :2] - target_m[:, :2], axis=1)
    k = int(np.argmin(np.abs(t_us - arrived_us)))
    window = dist[(t_us >= arrived_us) & (t_us <= arrived_us + hold_s * 1e6)]
    window = window if window.size else dist[k:k + 1]
    return float(dist[k]), float(np.median(window)), float(window.max())


def _off_truth(swarm: Swarm, tid: int, tg: Any) -> float:
    true_m = swarm.fleet.truth.target_position_m(tid, tg.time_us)
    return float(np.linalg.norm(tg.position_m[:2] - true_m[:2]))


def survey_report(swarm: Swarm, flights: dict[int, asyncio.Task[_common.DroneResult]]
                  ) -> str:
    """What a survey that found no target came to: each drone's target sightings (a
    track needs two that agree within 10 s; two drones disagreeing start none) and how
    its survey flight ended."""
    inputs = swarm.sup.inputs()
    seen = ", ".join(f"drone {s}: {sum(1 for o in inp.observations if o.kind == 'target')}"
                     for s, inp in sorted(inputs.items()))
    ends = []
    for s, t in sorted(flights.items()):
        if not t.done() or t.cancelled():
            ends.append(f"drone {s}: not finished")
        elif (exc := t.exception()) is not None:
            ends.append(f"drone {s}: failed: {exc}")
        else:
            ends.append(f"drone {s}: {_common.outcome_text(t.result())}")
    return f"target sightings {seen or 'none'}; survey flights {'; '.join(ends) or 'none'}"


def _newest(world: WorldModel, now_us: int) -> str:
    if not world.targets:
        return "none seen"
    age_s = min(now_us - t.time_us for t in world.targets.values()) / 1e6
    return f"the newest track is {age_s:.1f} s old"


def vehicle_time_us(swarm: Swarm) -> int:
    """The latest vehicle time seen (the clock world models and tracks are stamped in)."""
    return max(a.state.time_boot_us for a in swarm.sup.adapters.values())


def _size_px(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    return w, h


async def main(argv: list[str] | None = None) -> int:
    parser = _common.script_parser(__doc__)
    p = PursuitConfig
    parser.add_argument("--intercept-speed", type=float,
                        default=InterceptConfig.speed_mps, help="m/s towards the target")
    parser.add_argument("--track-sigma-mps", type=float, default=1.0,
                        help="chase once a target's velocity is known this well (1-sigma)")
    parser.add_argument("--track-max-age-s", type=float, default=10.0,
                        help="chase only a target seen this recently (vehicle time)")
    parser.add_argument("--lead-s", type=float, default=p.lead_s,
                        help="aim this far ahead of a close target (the chaser's lag)")
    parser.add_argument("--max-predict-s", type=float, default=p.max_predict_s,
                        help="never predict a target further past its newest sighting")
    parser.add_argument("--arrive-m", type=float, default=p.arrive_m,
                        help="arrived when the estimate puts the drone this close")
    parser.add_argument("--fresh-s", type=float, default=p.fresh_s,
                        help="... on a track seen at most this long ago")
    parser.add_argument("--reaim-period-s", type=float, default=0.2,
                        help="look at the latest world model this often (vehicle time)")
    parser.add_argument("--hold-s", type=float, default=InterceptConfig.hold_s,
                        help="follow the target this long after arriving (vehicle time)")
    parser.add_argument("--chase-budget-s", type=float, default=120.0,
                        help="vehicle seconds a chaser may take to arrive")
    parser.add_argument("--chaser-min-accepted", type=int,
                        default=ChaserTrustConfig.min_accepted,
                        help="a chaser needs this many contributions accepted by the fusion")
    parser.add_argument("--search-radius-m", type=float, default=60.0,
                        help="the search spiral turns back towards its centre past this")
    parser.add_argument("--search-alt-m", type=float, default=None,
                        help="search at this altitude (default: from the camera)")
    parser.add_argument("--target-max-speed-mps", type=float, default=2.0,
                        help="the fastest target the search pattern is sized for")
    parser.add_argument("--camera-hfov-deg", type=float, default=None,
                        help="the chasers' camera (default: sitl's, else 70)")
    parser.add_argument("--camera-size-px", type=_size_px, default=(640, 480),
                        help="... image WIDTHxHEIGHT in pixels")
    parser.add_argument("--camera-range-m", type=float, default=60.0,
                        help="... farthest it detects a target")
    parser.add_argument("--intercept-radius-m", type=float, default=FrameRule.radius_m,
                        help="arrival within this of the truth: the estimate plus the "
                             "chaser's frame error must fit in it (sitl: fail when the "
                             "true distance at arrival is larger)")
    parser.add_argument("--frame-k-sigma", type=float, default=FrameRule.k_sigma,
                        help="sigmas of the chaser's own frame counted in arrival")
    parser.add_argument("--frame-share", type=float, default=FrameRule.frame_share,
                        help="chasers whose k-sigma frame error is within this share of "
                             "the radius are preferred (GPS drones)")
    parser.add_argument("--hold-lead-s", type=float, default=p.hold_lead_s,
                        help="after arrival, lead the target by its velocity times this")
    parser.add_argument("--ack-wait-s", type=float, default=0.5,
                        help="a newer aim replaces a command unanswered this long "
                             "(vehicle time)")
    return await _common.run_script("intercept", intercept, parser.parse_args(argv))


if __name__ == "__main__":
    _common.main_entry(main)
