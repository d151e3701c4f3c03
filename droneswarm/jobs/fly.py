"""The main job, `droneswarm fly`: survey, fuse and merge, re-plan a revisit, fly it.

    result = await fly(FlyRequest(FleetSpec(sim=4)))             # bundled sitl fleet
    result = await fly(FlyRequest(FleetSpec(connect=(url, ...))))  # real vehicles

Steps: (1) a Swarm (fleet, recorder, supervisor) in a new run folder; (2) wait until every
drone is ready; (3) plan the survey (one lawnmower region per drone), validate it, upload
each plan and verify it by download, fly it, and give a dropped drone's region to the
others; (4) build the world model (fusion + pose-graph merge); (5) plan a revisit of
the weakest landmarks with the merged frames, validate, upload, fly; (6) build the final
world model, write the plans, the map, summary.txt and summary.json.

A run that fails before any vehicle was commanded leaves nothing behind (no run folder,
`logs/latest` untouched). `FlightJob.stop()` (the CLI calls it on SIGINT / SIGTERM) ends
a flight cleanly: the current phase is cancelled, the vehicles are told
`settings.fly.on_exit` (hold, rtl, land or none), and the log, plans, map and summary are
written for what was done; the result says `interrupted`.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import shutil
from collections.abc import Awaitable, Iterable, Mapping, Set
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from droneswarm.errors import DroneswarmError
from droneswarm.jobs.progress import NullProgress, Progress
from droneswarm.logs import FlightRecorder, new_run_dir, point_latest
from droneswarm.logs.live import LiveServer
from droneswarm.missions import (
    LostRegions,
    MissionCommand,
    MissionPlan,
    MissionValidationError,
    PlanningError,
    plan_revisit,
    plan_survey,
)
from droneswarm.missions.formats import export_plans
from droneswarm.report.jsondoc import write_summary_files
from droneswarm.report.mapplot import plot_map
from droneswarm.report.summary import (
    DroneRow,
    FlightSummary,
    RunInfo,
    ate_m,
    detections_world_m,
    frame_kind,
    landmark_rows,
    solo_estimates,
    solo_rows,
)
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.swarm import FleetSpec, PhaseReport, Swarm
from droneswarm.world.build import WorldBuild

T = TypeVar("T")


class FlightError(DroneswarmError):
    """A phase of the flight could not be completed."""


class _Stopped(Exception):
    """stop() was called: the phase in progress was cancelled."""


@dataclass(frozen=True)
class FlyRequest:
    """What to fly (`fleet`), with which settings, and where its run folder goes."""

    fleet: FleetSpec
    settings: SwarmSettings = field(default_factory=SwarmSettings)
    logs_root: Path = Path("logs")
    name: str = "fly"
    revisit: bool = True
    live_port: int | None = None  # serve the live view on 127.0.0.1:<port> (0: a free one)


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
    interrupted: bool = False
    on_exit: Mapping[int, str] = field(default_factory=dict)  # what each vehicle was told


def _times(n: int) -> str:
    return "once" if n == 1 else f"{n} times"


def merge_warnings(restarts: int, timeouts: int = 0, failed: int = 0) -> list[str]:
    """The run summary's warnings when the merge process died, a solve was stopped past
    its timeout (`supervisor.merge_timeout_s`), or a failed merge was not adopted."""
    out = []
    if restarts > 0:
        out.append(f"the merge process died {_times(restarts)} and was replaced: the merge "
                   f"it was solving each time was lost (GPS-denied drones rode on odometry "
                   f"until the next one); see the log")
    if timeouts > 0:
        out.append(f"a merge solve was stopped past its timeout {_times(timeouts)} "
                   f"(supervisor.merge_timeout_s, merge_timeout_factor): each was a failed "
                   f"merge; see the log")
    if failed > 0:
        out.append(f"{failed} failed merge{'s were' if failed > 1 else ' was'} not adopted: "
                   f"the world kept the last merge that solved (GPS-denied drones rode on "
                   f"odometry from it); the world model's notes say why")
    return out


def merge_health_lines(was: tuple[int, int, int], now: tuple[int, int, int]) -> list[str]:
    """What to say live when the merge's troubles (process restarts, solves stopped past
    their timeout, failed merges not adopted) grew since `was`."""
    out = []
    if now[0] > was[0]:
        out.append(f"the merge process died and was replaced ({now[0]} so far)")
    if now[1] > was[1]:
        out.append(f"a merge solve was stopped past its timeout ({now[1]} so far)")
    if now[2] > was[2]:
        out.append(f"a failed merge was not adopted; the last merge that solved is kept "
                   f"({now[2]} so far)")
    return out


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


def replan_drones(homes_m: Mapping[int, np.ndarray], lost: Set[int],
                  faulty: Iterable[int]) -> tuple[dict[int, np.ndarray], str]:
    """Who flies a dropped drone's region: every drone still flying but the quarantined
    ones (their camera's looks are excluded from the map, so a region given to them stays
    unmapped), unless only quarantined ones are left. Returns (homes of the chosen, a note
    to print or "")."""
    rest = {s: h for s, h in homes_m.items() if s not in lost}
    bad = sorted(set(faulty) & set(rest))
    trusted = {s: h for s, h in rest.items() if s not in bad}
    if not bad:
        return rest, ""
    if trusted:
        return trusted, (f"re-plan: quarantined drone{'s' if len(bad) > 1 else ''} {bad} "
                         "not given any of it (their looks are excluded from the map)")
    return rest, (f"re-plan: only quarantined drones {bad} are left to fly it; their looks "
                  "count only if they are cleared")


class FlightJob:
    """One run of the main job; `run()` does the steps of the module docstring."""

    def __init__(self, req: FlyRequest, progress: Progress | None = None) -> None:
        self.req = req
        self.settings = req.settings
        self.progress: Progress = progress or NullProgress()
        self.phases: list[PhaseReport] = []
        self.swarm: Swarm | None = None
        self.warnings: list[str] = []
        self.lost: set[int] = set()  # drones that dropped out of a phase
        self.phase_plans: dict[str, Mapping[int, MissionPlan]] = {}
        self.commanded = False  # a vehicle was sent a mission: the run folder is kept
        self.on_phase_started: Any = None  # test hook: called with (job, phase name)
        self.live: LiveServer | None = None  # the live view, while the flight runs
        self._stop = asyncio.Event()
        self._merge_health = (0, 0, 0)  # merge process restarts, timeouts, failed merges

    def stop(self) -> None:
        """End the flight early, cleanly (see the module docstring). Safe from a signal
        handler running in the event loop."""
        self._stop.set()

    # ---- helpers --------------------------------------------------------------------------
    def _log(self, message: str, level: str = "info", summary: bool = True) -> None:
        """Print, record in the log, and (warnings and errors, unless summary is False:
        the run summary says it another way) keep for the run summary."""
        if level in ("warning", "error") and summary:
            self.warnings.append(message)
        self.progress.status(f"{level}: {message}" if level != "info" else message)
        sw = self.swarm
        if sw is not None and sw.recorder is not None and sw._sup is not None:
            sw.recorder.write_log(sw.sup._now_us(), level, "flight", message)

    async def _unless_stopped(self, aw: Awaitable[T]) -> T:
        """Await aw, or cancel it and raise _Stopped as soon as stop() is called."""
        if self._stop.is_set():
            raise _Stopped
        task: asyncio.Task[T] = asyncio.ensure_future(aw)
        stopper = asyncio.ensure_future(self._stop.wait())
        try:
            await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stopper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await stopper
            if not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task
        if task.cancelled():
            raise _Stopped
        return task.result()

    def _open_recorder(self, swarm: Swarm) -> FlightRecorder:
        return FlightRecorder(self.run_dir, config=swarm.settings.as_dict(),
                              scenario=swarm.scenario_dict, name=self.req.name,
                              mirror=None if self.live is None else self.live.publish)

    def _record_truth(self, sw: Swarm) -> None:
        """The simulator's true drone poses to /drone/<N>/truth (world frame), when the
        fleet is simulated: what `logs export` compares the world-frame estimates with."""
        truth, rec = sw.truth, sw.recorder
        if truth is None or rec is None:
            return
        t_us = sw.sup._now_us()
        for sysid in sorted(sw.sup.records):
            try:
                pos, yaw = truth.position_world_m(sysid), truth.yaw_world_rad(sysid)
            except KeyError:  # not a simulated vehicle
                continue
            rec.write_truth(sysid, t_us, pos, yaw)

    async def _phase(self, name: str, plans: Mapping[int, MissionPlan], build: WorldBuild,
                     folder: str | None = None) -> None:
        """One flight phase; its plans are written to missions/<folder or name>/."""
        sw = self.swarm
        assert sw is not None

        def tick(progress: float) -> None:
            self._record_truth(sw)
            health = (sw.sup.merge_process_restarts, sw.sup.merge_timeouts,
                      sw.sup.merges_failed)
            for line in merge_health_lines(self._merge_health, health):
                self._log(line, "warning", summary=False)  # the summary counts them
            self._merge_health = health
            latest = sw.sup.latest
            if latest is not None:
                detections = {s: r.status.detections for s, r in sw.sup.records.items()}
                self.progress.update(latest.world, progress, name, detections)

        def flying() -> None:
            if self.on_phase_started is not None:
                self.on_phase_started(self, name)

        self.commanded = True
        self.phase_plans[folder or name] = plans  # written out even if the phase is cut short
        self._log(f"{name}: uploading to drones {sorted(plans)}")
        report = await self._unless_stopped(sw.run_phase(name, plans, build, tick, flying))
        for s, out in report.outcomes.items():
            for n in out.notes:
                self._log(f"{name}: drone {s} {n}", "warning")
            if not out.completed:
                self._log(f"{name}: drone {s} {out.reason}", "warning")
        self.lost.update(s for s in report.outcomes if not report.outcomes[s].completed)
        self.phases.append(report)
        if report.outcomes and not report.drones:
            raise FlightError(f"{name}: no drone completed its mission (see warnings)")
        self._log(f"{name}: drones {list(report.drones)} done in {report.wall_s:.1f} s")

    # ---- the run --------------------------------------------------------------------------
    async def run(self) -> FlightResult:
        req = self.req
        root_existed = req.logs_root.exists()
        self.run_dir = new_run_dir(req.logs_root, req.name, latest=False)
        try:
            result = await self._run()
        except BaseException:
            if not self.commanded:  # nothing flew: leave nothing behind
                shutil.rmtree(self.run_dir, ignore_errors=True)
                if not root_existed:
                    with contextlib.suppress(OSError):
                        req.logs_root.rmdir()
            raise
        point_latest(req.logs_root, self.run_dir)
        return result

    async def _run(self) -> FlightResult:
        if self.req.live_port is None:
            return await self._fly()
        async with LiveServer(port=self.req.live_port) as live:
            self.live = live
            self._log(f"live view (Foxglove WebSocket): {live.url}")
            try:
                return await self._fly()
            finally:
                self.live = None

    async def _fly(self) -> FlightResult:
        req = self.req
        interrupted = False
        on_exit: Mapping[int, str] = {}
        async with Swarm(req.fleet, self.settings, open_recorder=self._open_recorder,
                         on_status=self.progress.status, keys_dir=self.run_dir / "keys") as sw:
            self.swarm = sw
            self.settings = settings = sw.settings  # with the scenario's survey settings
            try:
                build = await self._unless_stopped(sw.ready())
            except _Stopped:
                raise FlightError("interrupted before any drone was commanded") from None
            (self.run_dir / "config.json").write_text(json.dumps(settings.as_dict(), indent=2))
            with self.progress:
                try:
                    build = await self._fly_phases(sw, build)
                except _Stopped:
                    interrupted = True
                    self._log(f"interrupted: telling every vehicle to {settings.fly.on_exit}",
                              "warning")
                    on_exit = await sw.command_all(settings.fly.on_exit)
                    for s, what in sorted(on_exit.items()):
                        self._log(f"drone {s}: {what}")
                build = await sw.sup.final_build()
                self.progress.update(build.world, 1.0, "interrupted" if interrupted else "done")
            files = self._write_outputs(sw, build, interrupted, on_exit)
            log_path = sw.recorder.path if sw.recorder is not None else self.run_dir
            summary, has_truth = self._summary
        return FlightResult(self.run_dir, log_path, build, summary, has_truth,
                            tuple(self.phases), tuple(files), tuple(self.warnings),
                            interrupted, on_exit)

    async def _fly_phases(self, sw: Swarm, build: WorldBuild) -> WorldBuild:
        settings = self.settings
        assert sw.polygon_m is not None
        survey = plan_survey(sw.polygon_m, sw.homes_m, sw.origin, settings.survey)
        await self._phase("survey", survey.plans, build)
        # the others fly what a dropped drone was given: its strip, and any share of a
        # re-plan it took over and then dropped as well
        owed = LostRegions(survey)
        while todo := owed.take(frozenset(self.lost)):
            for k, (lost, region) in enumerate(todo):
                latest = sw.sup.latest
                rest, out = replan_drones(sw.homes_m, self.lost, latest.world.faulty_drones
                                          if latest is not None else ())
                if out:
                    self._log(out, "warning")
                if not rest:
                    left = sorted({s for s, _r in todo[k:]})
                    self._log(f"drones {left} dropped out and no drone is left to fly "
                              "their regions", "warning")
                    break
                replan = plan_survey(region, rest, sw.origin, settings.survey)
                owed.assign(replan)
                n = sum(1 for s, _r in todo[:k] if s == lost)
                folder = f"replan-{lost}" if n == 0 else f"replan-{lost}-{n + 1}"
                self._log(f"drone {lost} dropped out: its region goes to drones "
                          f"{sorted(rest)}", "warning")
                await self._phase(f"survey re-plan for drone {lost}", replan.plans, build,
                                  folder)
        build = await self._unless_stopped(sw.sup.build_now())
        self._log(f"survey done: {len(build.world.landmarks)} landmarks, faulty drones "
                  f"{build.world.faulty_drones or 'none'}")
        if not (self.req.revisit and settings.fly.revisit):
            return build
        usable = {s: d for s, d in build.world.drones.items()
                  if not d.faulty and d.link_ok and d.frame_known}
        skipped = sorted(set(build.world.drones) - set(usable))
        if skipped:
            self._log(f"revisit: drones {skipped} not used (faulty, link lost or frame "
                      "unknown)", "warning")
        try:
            rv = plan_revisit(build.world, settings.revisit, drones=usable, homes_m=sw.homes_m)
            rv_plans = layered(rv.plans, settings.survey.alt_step_m)
            if rv_plans:
                await self._phase("revisit", rv_plans, build)
            else:
                self._log("revisit: nothing to revisit")
        except (PlanningError, MissionValidationError) as exc:
            # nothing was uploaded: the survey's world model stands
            self._log(f"revisit refused: {exc}", "warning")
            self.phases.append(PhaseReport(f"revisit refused: {exc}", (), 0.0, {}))
        return build

    def _write_outputs(self, sw: Swarm, build: WorldBuild, interrupted: bool,
                       on_exit: Mapping[int, str]) -> list[Path]:
        files: list[Path] = []
        fence = sw.rules().geofence_ned_m if sw.polygon_m is not None else None
        for folder, plans in self.phase_plans.items():
            files += export_plans(self.run_dir / "missions" / folder, plans,
                                  sw.autopilots(), geofence_ned_m=fence)
        summary, has_truth, truth_tags, truth_tracks, tracks = self._summarize(sw, build)
        self._summary = (summary, has_truth)
        inputs = sw.sup.inputs()
        excluded = {s: detections_world_m(inputs[s].observations, build.frames.get(s),
                                          sw.launch_frames.get(s))
                    for s in build.world.faulty_drones if s in inputs}
        files.append(plot_map(build.world, self.run_dir / "map.png", trajectories_m=tracks,
                              truth_tags_m=truth_tags, truth_trajectories_m=truth_tracks,
                              frames={d.sysid: d.frame for d in summary.drones},
                              field_ne_m=sw.polygon_m, geofence_ne_m=fence,
                              rejected_m=excluded, title=f"droneswarm {self.req.name}"))
        for message in merge_warnings(sw.sup.merge_process_restarts, sw.sup.merge_timeouts,
                                      sw.sup.merges_failed):
            self._log(message, "warning")
        run = RunInfo.of(self.phases, self.warnings, interrupted, on_exit)
        files += write_summary_files(self.run_dir, summary, run)
        return files

    def _summarize(self, sw: Swarm, build: WorldBuild) -> tuple[Any, ...]:
        sup = sw.sup
        inputs = sup.inputs()
        truth = sw.truth
        truth_tags = truth.tags if truth is not None else None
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
                T0 = sw.launch_frames.get(s, np.eye(4))
                world_track = local @ T0[:3, :3].T + T0[:3, 3] if len(local) else local
            tracks[s] = world_track
            before = after = None
            if truth is not None and len(t_us) >= 3:
                tt, tp = truth.trajectory(s)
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
                                   d.frame_known, frame_kind(s, build, sw.gps_drones),
                                   d.link_ok))
        target_err: dict[int, float] = {}
        if truth is not None:
            for tid, tg in build.world.targets.items():
                if tid in truth.targets:
                    target_err[tid] = float(np.linalg.norm(
                        tg.position_m - truth.target_position_m(tid, tg.time_us)))
        shared = sum(inp.submap.nbytes for inp in inputs.values() if inp.mapped)
        raw = sum(inp.submap.raw_nbytes for inp in inputs.values() if inp.mapped)
        solo = solo_estimates(build, inputs, self.settings.fusion)
        summary = FlightSummary(
            landmarks=landmark_rows(build, solo, truth_tags),
            drones=tuple(drones), target_errors_m=target_err, bytes_shared=shared, bytes_raw=raw,
            solo=solo_rows(build, solo, truth_tags) if truth_tags is not None else (),
            has_truth=truth is not None, notes=build.notes,
        )
        return summary, truth is not None, truth_tags, truth_tracks, tracks


async def fly(req: FlyRequest, progress: Progress | None = None) -> FlightResult:
    """Run the main job (see the module docstring) and return its result."""
    return await FlightJob(req, progress).run()
