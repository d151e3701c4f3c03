"""The main job, `droneswarm fly`: survey, fuse and merge, re-plan a revisit, fly it.

    result = await fly(FlyRequest(sim=4))            # bundled sitl fleet, default scenario
    result = await fly(FlyRequest(connect=[url, ...]))  # real vehicles, no ground truth

Steps: (1) start the fleet (sim) and a SwarmSupervisor with a FlightRecorder in a new run
folder; (2) wait for every drone and for the GPS drones' frames; (3) plan the survey
(one lawnmower region per drone), validate it, upload each plan and verify it by
download, fly it; (4) build the world model (fusion + pose-graph merge); (5) plan a
revisit of the weakest landmarks with the merged frames, validate, upload, fly; (6) build
the final world model, write the .plan files, the map picture and the summary.
Everything a phase does is recorded in the run's MCAP log.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.config import apply_overrides, as_dict, load_config_file
from droneswarm.display import Display, QuietDisplay, make_display
from droneswarm.errors import DroneswarmError
from droneswarm.geo import GeoOrigin
from droneswarm.logs import FlightRecorder, new_run_dir
from droneswarm.mavlink.adapter import DroneAdapter
from droneswarm.missions import (
    DroneFrame,
    MissionCommand,
    MissionPlan,
    MissionValidationError,
    PlanningError,
    SafetyRules,
    UploadablePlans,
    check_plans,
    plan_revisit,
    plan_survey,
    replan_lost_region,
)
from droneswarm.missions.formats import export_plans
from droneswarm.report.mapplot import plot_map
from droneswarm.report.summary import (
    DroneRow,
    FlightSummary,
    ate_m,
    landmark_rows,
    solo_estimates,
    solo_rows,
    summary_tables,
)
from droneswarm.settings import SwarmSettings
from droneswarm.supervisor import SupervisorError, SwarmSupervisor
from droneswarm.worldbuild import WorldBuild

LANDED_ON_GROUND = 1


class FlightError(DroneswarmError):
    """A phase of the flight could not be completed."""


@dataclass(frozen=True)
class FlyRequest:
    """What to fly. Exactly one of sim (number of sitl drones) or connect (URLs)."""

    sim: int | None = None
    connect: tuple[str, ...] = ()
    scenario: Path | None = None
    settings: SwarmSettings = field(default_factory=SwarmSettings)
    logs_root: Path = Path("logs")
    name: str = "fly"
    revisit: bool = True


@dataclass(frozen=True)
class PhaseReport:
    name: str
    drones: tuple[int, ...]
    wall_s: float
    uploads: Mapping[int, str]


@dataclass(frozen=True)
class FlightResult:
    run_dir: Path
    log_path: Path
    build: WorldBuild
    summary: FlightSummary
    has_truth: bool
    phases: tuple[PhaseReport, ...]
    files: tuple[Path, ...]
    warnings: tuple[str, ...] = ()


# ---- planning helpers --------------------------------------------------------------------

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
    f = settings.fly
    return SafetyRules(
        geofence_ned_m=grow_polygon(polygon_m, f.geofence_margin_m), min_alt_m=f.min_alt_m,
        max_alt_m=f.max_alt_m, min_separation_m=f.min_separation_m,
        separation=f.separation,  # type: ignore[arg-type]  # SafetyRules checks the value
    )


def layered(plans: Mapping[int, MissionPlan], step_m: float) -> dict[int, MissionPlan]:
    """The plans with drone k (in sysid order) flying step_m * k higher: drones whose paths
    cross in plan view then pass above each other."""
    out: dict[int, MissionPlan] = {}
    for rank, sysid in enumerate(sorted(plans)):
        plan = plans[sysid]
        lift = np.array([0.0, 0.0, -step_m * rank])
        items = tuple(
            it if it.position_m is None or it.command is MissionCommand.LAND
            else dataclasses.replace(it, position_m=np.asarray(it.position_m) + lift)
            for it in plan.items
        )
        out[sysid] = dataclasses.replace(plan, items=items)
    return out


def drone_frame(adapter: DroneAdapter, world_from_local: np.ndarray) -> DroneFrame | None:
    """The frame a drone's autopilot reads mission positions in (None: the world frame)."""
    home = adapter.home_global
    if home is None:
        return None
    return DroneFrame(np.asarray(world_from_local, dtype=float), GeoOrigin(*home))


# ---- the job -------------------------------------------------------------------------------

class FlightJob:
    """One run of the main job; `run()` does the steps of the module docstring."""

    def __init__(self, req: FlyRequest, display: Display) -> None:
        self.req = req
        self.settings = req.settings
        self.display = display
        self.phases: list[PhaseReport] = []
        self.fleet: Any = None  # sitl.fleet.SimFleet when simulated
        self.scenario: Any = None
        self.sup: SwarmSupervisor | None = None
        self.homes_m: dict[int, np.ndarray] = {}
        self.launch_frames: dict[int, np.ndarray] = {}
        self.warnings: list[str] = []
        self.lost: set[int] = set()  # drones that dropped out of a phase (link, start, takeoff)
        self.on_phase_started: Any = None  # test hook: called with (job, phase name)

    # ---- helpers ----
    def _log(self, message: str, level: str = "info") -> None:
        if level in ("warning", "error"):
            self.warnings.append(message)
        sup = self.sup
        if sup is not None and sup.recorder is not None:
            sup.recorder.write_log(sup._now_us(), level, "flight", message)

    def _world_frames(self, build: WorldBuild) -> dict[int, np.ndarray]:
        """Best known world_from_local per drone: merged/GPS, else the assumed launch frame."""
        frames = {s: np.asarray(T) for s, T in build.world_from_local.items()}
        for s, T in self.launch_frames.items():
            frames.setdefault(s, T)
        return frames

    async def _wait_ready(self, sup: SwarmSupervisor, sysids: Sequence[int]) -> None:
        """Every drone has a pose and a home; GPS drones have enough GPS/odometry pairs."""
        need = self.settings.world.gps_min_samples
        deadline = time.monotonic() + self.settings.supervisor.discover_timeout_s
        while time.monotonic() < deadline:
            recs = sup.records
            ready = all(
                s in recs and recs[s].last_pose is not None
                and sup.adapters[s].home_global is not None
                and (not sup.adapters[s].state.gps_fix_type >= 3
                     or len(recs[s].gps_offsets_m) >= need)
                for s in sysids
            )
            if ready:
                return
            await asyncio.sleep(0.1)
        raise FlightError(f"drones {list(sysids)} did not report pose, home and GPS in time")

    async def _upload(self, sup: SwarmSupervisor, cleared: UploadablePlans,
                      frames: Mapping[int, np.ndarray], gps_drones: set[int]) -> dict[int, str]:
        async def one(sysid: int) -> str:
            adapter = sup.adapters[sysid]
            frame = None if sysid in gps_drones else drone_frame(adapter, frames[sysid])
            rows = cleared.upload_rows(sysid, frame)
            res = await asyncio.wait_for(adapter.upload_and_verify(rows),
                                         self.settings.fly.upload_timeout_s)
            if sup.recorder is not None:
                sup.recorder.write_mission(sysid, sup._now_us(), rows)
            msg = f"drone {sysid}: mission of {res.count} items uploaded and verified"
            self._log(msg)
            return msg

        results = await asyncio.gather(*(one(s) for s in cleared.sysids), return_exceptions=True)
        out: dict[int, str] = {}
        for sysid, r in zip(cleared.sysids, results, strict=True):
            if isinstance(r, BaseException):
                self._log(f"drone {sysid}: mission upload failed: {r}", "error")
                out[sysid] = f"FAILED: {r}"
            else:
                out[sysid] = r
        return out

    async def _fly_one(self, a: DroneAdapter, phase: str) -> bool:
        """Arm, start, and follow one drone until it is back on the ground (True), or until
        it drops out (False, logged): no takeoff, or a link lost for link_lost_replan_s."""
        cfg = self.settings.fly
        s = a.sysid

        def airborne(st: Any) -> bool:
            return bool(st.armed and st.landed_state != LANDED_ON_GROUND)

        def down_or_lost(st: Any) -> bool:
            return (not st.armed and st.landed_state == LANDED_ON_GROUND) or not st.link_up

        try:
            await a.arm()
            await a.start_mission()
        except DroneswarmError as exc:
            self._log(f"{phase}: drone {s} could not start its mission: {exc}", "error")
            return False
        try:
            await a.wait_for(airborne, timeout_s=cfg.takeoff_grace_s)
        except TimeoutError:
            st = a.state
            self._log(f"{phase}: drone {s} did not take off within {cfg.takeoff_grace_s:g} s "
                      f"(mode {st.mode}, mission item {st.mission_seq}/{st.mission_total})",
                      "warning")
            return False
        while True:
            try:
                st = await a.wait_for(down_or_lost, timeout_s=cfg.mission_timeout_s)
            except TimeoutError:
                self._log(f"{phase}: drone {s} still flying after {cfg.mission_timeout_s:g} s",
                          "error")
                return False
            if st.link_up:
                return True
            try:  # the link dropped: give it link_lost_replan_s to come back
                await a.wait_for(lambda st: st.link_up, timeout_s=cfg.link_lost_replan_s)
            except TimeoutError:
                self._log(f"{phase}: drone {s} lost its link; not waiting for it", "warning")
                return False

    async def _fly_missions(self, sup: SwarmSupervisor, sysids: Sequence[int], phase: str
                            ) -> list[int]:
        """Fly every drone's mission at once; the drones that completed it, in order."""
        tasks = {s: asyncio.create_task(self._fly_one(sup.adapters[s], phase)) for s in sysids}
        try:
            while not all(t.done() for t in tasks.values()):
                latest = sup.latest
                if latest is not None:
                    progress = 0.0
                    for s in sysids:
                        st = sup.adapters[s].state
                        progress += min(1.0, (st.mission_reached + 1) / max(1, st.mission_total))
                    detections = {s: r.status.detections for s, r in sup.records.items()}
                    self.display.update(latest.world, progress / len(sysids), phase, detections)
                await asyncio.wait(tasks.values(), timeout=0.25)
        finally:
            for t in tasks.values():
                t.cancel()
        done = [s for s, t in tasks.items() if not t.cancelled() and t.result()]
        self.lost.update(s for s in sysids if s not in done)
        return done

    async def _phase(self, sup: SwarmSupervisor, name: str, plans: Mapping[int, MissionPlan],
                     polygon_m: np.ndarray, build: WorldBuild, gps_drones: set[int]) -> None:
        t0 = time.monotonic()
        cleared = check_plans(plans, safety_rules(self.settings, polygon_m), build.world.drones)
        uploads = await self._upload(sup, cleared, self._world_frames(build), gps_drones)
        ok = [s for s in cleared.sysids if not uploads[s].startswith("FAILED")]
        self.lost.update(s for s in cleared.sysids if s not in ok)
        flown: list[int] = []
        if ok:
            if self.on_phase_started is not None:
                self.on_phase_started(self, name)
            flown = await self._fly_missions(sup, ok, name)
            if not flown:
                raise FlightError(f"{name}: no drone completed its mission (see warnings)")
        self.phases.append(PhaseReport(name, tuple(flown), time.monotonic() - t0, uploads))

    # ---- the run ----
    async def run(self) -> FlightResult:
        req, settings = self.req, self.settings
        run_dir = new_run_dir(req.logs_root, req.name)
        (run_dir / "config.json").write_text(json.dumps(as_dict(settings), indent=2))
        scenario_dict: dict[str, Any] | None = None
        origin: GeoOrigin | None = None
        urls: list[str] = list(req.connect)
        polygon_m: np.ndarray | None = None
        async with contextlib.AsyncExitStack() as stack:
            if req.sim is not None:
                from sitl.fleet import SimFleet
                from sitl.scenario import default_scenario_path, load_scenario

                path = req.scenario or default_scenario_path()
                scenario_dict = json.loads(await asyncio.to_thread(Path(path).read_text))
                vehicles = scenario_dict.get("vehicles", [])
                if req.sim < 1 or req.sim > len(vehicles):
                    raise FlightError(f"--sim {req.sim}: scenario {path} has {len(vehicles)} "
                                      "vehicles")
                scenario_dict = {**scenario_dict, "vehicles": vehicles[: req.sim]}
                self.scenario = load_scenario(scenario_dict)
                sim = settings.sim
                self.fleet = await stack.enter_async_context(SimFleet(
                    self.scenario, speedup=sim.speedup, seed=sim.seed, base_port=sim.base_port,
                    camera_mode=sim.camera_mode))  # type: ignore[arg-type]
                urls = self.fleet.urls
                origin = self.scenario.origin.geo()
                polygon_m = np.array(self.scenario.survey.polygon_ned_m, dtype=float)
                for v in self.scenario.vehicles:
                    T = np.eye(4)
                    T[:3, 3] = v.start_ned_m  # where the crew put it; its yaw is unknown
                    self.launch_frames[v.sysid] = T
                survey_cfg = dataclasses.replace(
                    settings.survey, alt_m=self.scenario.survey.altitude_m,
                    speed_mps=self.scenario.survey.speed_mps)
                self.settings = settings = dataclasses.replace(settings, survey=survey_cfg)
            elif req.scenario is not None:
                from sitl.scenario import load_scenario

                sc = load_scenario(req.scenario)
                polygon_m = np.array(sc.survey.polygon_ned_m, dtype=float)
            recorder = stack.enter_context(FlightRecorder(
                run_dir, config=as_dict(settings), scenario=scenario_dict, name=req.name))
            sup = await stack.enter_async_context(SwarmSupervisor(
                urls, settings, origin=origin, recorder=recorder,
                expected_sysids=self.fleet.sysids if self.fleet is not None else None))
            self.sup = sup
            n_expected = len(self.fleet.sysids) if self.fleet is not None else len(urls)
            sysids = await sup.wait_for_drones(n_expected)
            await self._wait_ready(sup, sysids)
            build = await sup.build_now()
            gps_drones = {s for s in sysids if s in build.world_from_local}
            frames = self._world_frames(build)
            for s in sysids:
                frames.setdefault(s, np.eye(4))
            self.homes_m = {s: frames[s][:3, 3].copy() for s in sysids}
            if polygon_m is None:  # real vehicles without a scenario: a field beside drone 1
                h = self.homes_m[sysids[0]]
                polygon_m = np.array([[h[0] + 5, h[1]], [h[0] + 65, h[1]],
                                      [h[0] + 65, h[1] + 60], [h[0] + 5, h[1] + 60]])
            origin = sup.origin or GeoOrigin(0.0, 0.0, 0.0)
            with self.display:
                # survey
                survey = plan_survey(polygon_m, self.homes_m, origin, settings.survey)
                await self._phase(sup, "survey", survey.plans, polygon_m, build, gps_drones)
                phase_plans: dict[str, Mapping[int, MissionPlan]] = {"survey": survey.plans}
                for lost in sorted(self.lost):  # the others fly what the dropped drone did not
                    rest = {s: h for s, h in self.homes_m.items() if s not in self.lost}
                    if not rest:
                        break
                    survey = replan_lost_region(survey, lost, rest, origin, settings.survey)
                    name = f"survey re-plan for drone {lost}"
                    self._log(f"{name}: its region goes to drones {sorted(rest)}", "warning")
                    await self._phase(sup, name, survey.plans, polygon_m, build, gps_drones)
                    phase_plans[f"replan-{lost}"] = survey.plans
                build = await sup.build_now()
                self._log(f"survey done: {len(build.world.landmarks)} landmarks, faulty drones "
                          f"{build.world.faulty_drones}")
                # revisit the weakest landmarks, with the merged frames
                if req.revisit and settings.fly.revisit:
                    try:
                        usable = {s: d for s, d in build.world.drones.items()
                                  if not d.faulty and d.link_ok and d.frame_known}
                        rv = plan_revisit(build.world, settings.revisit, drones=usable,
                                          homes_m=self.homes_m)
                        rv_plans = layered(rv.plans, settings.survey.alt_step_m)
                        if rv_plans:
                            await self._phase(sup, "revisit", rv_plans, polygon_m, build,
                                              gps_drones)
                            phase_plans["revisit"] = rv_plans
                    except (PlanningError, MissionValidationError) as exc:
                        # nothing was uploaded: the survey's world model stands
                        self._log(f"revisit refused: {exc}", "warning")
                        self.phases.append(PhaseReport(f"revisit refused: {exc}", (), 0.0, {}))
                build = await sup.final_build()
                self.display.update(build.world, 1.0, "done", None)
            fence = safety_rules(settings, polygon_m).geofence_ned_m
            files: list[Path] = []
            for phase, plans in phase_plans.items():
                files += export_plans(run_dir / "missions" / phase, plans, geofence_ned_m=fence)
            summary, has_truth, truth_tags, truth_tracks, tracks = self._summarize(sup, build)
            png = plot_map(build.world, run_dir / "map.png", trajectories_m=tracks,
                           truth_tags_m=truth_tags, truth_trajectories_m=truth_tracks,
                           title=f"droneswarm {req.name}")
            files.append(png)
            log_path = recorder.path
        return FlightResult(run_dir, log_path, build, summary, has_truth, tuple(self.phases),
                            tuple(files), tuple(self.warnings))

    def _summarize(self, sup: SwarmSupervisor, build: WorldBuild) -> tuple:
        inputs = sup.inputs()
        fleet = self.fleet
        truth_tags = fleet.truth.tags if fleet is not None else None
        tracks: dict[int, np.ndarray] = {}
        truth_tracks: dict[int, np.ndarray] = {}
        drones = []
        merge = build.merge
        for s in sorted(inputs):
            t_us, local = sup.records[s].trajectory_local()
            fr = build.frames.get(s)
            if fr is not None and len(local):
                world_track = np.array([fr.at(int(t))[:3, :3] @ p + fr.at(int(t))[:3, 3]
                                        for t, p in zip(t_us, local, strict=True)])
            else:
                T = self.launch_frames.get(s, np.eye(4))
                world_track = local @ T[:3, :3].T + T[:3, 3] if len(local) else local
            tracks[s] = world_track
            before = after = None
            if fleet is not None and len(t_us) >= 3:
                tt, tp = fleet.truth.trajectory(s)
                truth_tracks[s] = tp
                truth_at = np.column_stack([np.interp(t_us, tt, tp[:, k]) for k in range(3)])
                before = ate_m(local, truth_at, align=True)
                if merge is not None and s in merge.keyframe_poses_world:
                    kt = np.asarray(merge.keyframe_times_us[s])
                    kp = np.asarray(merge.keyframe_poses_world[s])[:, :3, 3]
                    kt_truth = np.column_stack([np.interp(kt, tt, tp[:, k]) for k in range(3)])
                    after = ate_m(kp, kt_truth, align=False)
                else:
                    after = ate_m(world_track, truth_at, align=False)
            d = build.world.drones[s]
            drones.append(DroneRow(s, before, after, build.accepted.get(s, 0),
                                   build.rejected.get(s, 0), d.faulty, d.fault_evidence,
                                   d.frame_known))
        target_err: dict[int, float] = {}
        if fleet is not None:
            for tid, tg in build.world.targets.items():
                if tid in fleet.truth.targets:
                    target_err[tid] = float(np.linalg.norm(
                        tg.position_m - fleet.truth.target_position_m(tid, tg.time_us)))
        shared = sum(inp.submap.nbytes for inp in inputs.values() if inp.mapped)
        raw = sum(inp.submap.raw_nbytes for inp in inputs.values() if inp.mapped)
        solo = solo_estimates(build, inputs, self.settings.fusion)
        summary = FlightSummary(
            landmarks=landmark_rows(build, solo, truth_tags),
            drones=tuple(drones), target_errors_m=target_err, bytes_shared=shared, bytes_raw=raw,
            solo=solo_rows(build, solo, truth_tags) if truth_tags is not None else (),
        )
        return summary, fleet is not None, truth_tags, truth_tracks, tracks


async def fly(req: FlyRequest, display: Display | None = None) -> FlightResult:
    """Run the main job (see the module docstring) and return its result."""
    if (req.sim is None) == (not req.connect):
        raise FlightError("fly needs exactly one of sim=N or connect=[URL, ...]")
    return await FlightJob(req, display or QuietDisplay()).run()


# ---- CLI glue --------------------------------------------------------------------------------

def settings_from_args(args: Any) -> SwarmSettings:
    settings = SwarmSettings()
    if getattr(args, "config", None):
        settings = load_config_file(SwarmSettings, args.config)
    return apply_overrides(settings, getattr(args, "overrides", []) or [])


async def run_fly_command(args: Any) -> int:
    from rich.console import Console

    settings = settings_from_args(args)
    sim_over: dict[str, Any] = {}
    if args.speedup is not None:
        sim_over["speedup"] = args.speedup
    if args.seed is not None:
        sim_over["seed"] = args.seed
    if sim_over:
        settings = dataclasses.replace(settings, sim=dataclasses.replace(settings.sim, **sim_over))
    sim = args.sim if args.sim is not None else (None if args.connect else 4)
    req = FlyRequest(sim=sim, connect=tuple(args.connect), scenario=args.scenario,
                     settings=settings, logs_root=args.logs, name=args.name,
                     revisit=not args.no_revisit)
    console = Console()
    t0 = time.monotonic()
    try:
        result = await fly(req, make_display(args.quiet))
    except SupervisorError as exc:
        raise FlightError(str(exc)) from exc
    for table in summary_tables(result.summary, result.has_truth):
        console.print(table)
    for ph in result.phases:
        console.print(f"{ph.name}: drones {list(ph.drones)} in {ph.wall_s:.1f} s")
    for w in result.warnings:
        console.print(f"[yellow]warning:[/yellow] {w}")
    console.print(f"run folder: {result.run_dir}")
    console.print(f"flight log: {result.log_path}")
    for f in result.files:
        console.print(f"  {f}")
    faulty = result.build.world.faulty_drones
    console.print(f"faulty drones: {faulty if faulty else 'none'}; "
                  f"{len(result.build.world.landmarks)} landmarks; "
                  f"wall time {time.monotonic() - t0:.1f} s")
    return 0
