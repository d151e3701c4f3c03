"""`droneswarm replay`: re-run the supervisor on a recorded flight (MCAP or .tlog).

The recorded raw MAVLink frames are fed, in their recorded order and with their
recorded receive times, into `feed://` links, through the same adapters and supervisor
as a live run. Every world version the live run published is rebuilt from the same cut
(each drone's recorded event count, droneswarm.world.versions) with the same merge
decisions, and compared with the recorded one by digest (`ReplayResult.versions_checked`,
`versions_differ`). With the recorded settings every version and the final world model
must come out bit-identical to the ones the live run wrote (`ReplayResult.reproduced`); with other
settings (`--set fusion.gate_confidence=0.99`) it is a what-if. Either way the replay
writes a new log (under ./logs unless `out` is given) and never overwrites anything.
`reuse_merges` (`--fast`): each pose-graph merge whose inputs hash to one the log
recorded (`/swarm/merge`, droneswarm.world.mergelog) takes the recorded result instead of
solving again; everything downstream of the merges is rebuilt and compared as always, so
a recorded merge that does not fit still shows as differing versions. Logs without the
channel replay with every merge solved. With `--fast`, a whole-flight replay (a what-if
too, unless it changes the adapter or signing settings, which decide the events) also
takes each drone's folded events from the log's `/swarm/inputs`
(droneswarm.logs.inputcodec) instead of parsing the frames again: every version is still
rebuilt from its cut and compared, the final model too, but the transport, signatures,
adapters and stage channels are not re-run (a replay without --fast re-derives the events
from the frames, and checks that stage as well). Its new log holds the rebuilt versions,
the world models and the inputs, not the frames. A log without usable inputs (older, cut
short, damaged) replays from its frames, and the result says why.
Recorded settings this version does not know (a log from another droneswarm version, an
imported .tlog) are reported in `ReplayResult.ignored_settings` and otherwise ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from droneswarm.aio import cancel_all
from droneswarm.errors import ConfigError
from droneswarm.fusion.kernels import warm as warm_kernels
from droneswarm.geo import GeoOrigin
from droneswarm.logs import FlightLog, FlightRecorder, LogError, ReplayStats, replay_frames
from droneswarm.logs.compare import first_difference
from droneswarm.logs.inputcodec import SCHEMA_INPUTS, TOPIC_INPUTS, InputStreams
from droneswarm.logs.mergecodec import SCHEMA_MERGE, TOPIC_MERGE, merge_from_json
from droneswarm.logs.replay import check_range, recorded_links
from droneswarm.logs.whatif import WhatIfDiff, whatif_diff
from droneswarm.logs.worldcodec import world_from_json
from droneswarm.mavlink.keys import load_key_file
from droneswarm.settings import SwarmSettings, settings_from
from droneswarm.swarm.supervisor import (
    TOPIC_ORIGIN,
    TOPIC_REPLAY_CUT,
    TOPIC_WORLD_FINAL,
    SwarmSupervisor,
)
from droneswarm.world import WorldModel
from droneswarm.world.build import WorldBuild
from droneswarm.world.mergelog import Solved
from droneswarm.world.versions import TOPIC_WORLD_VERSION, ReplayPlan, VersionRecord

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayRequest:
    log: Path
    overrides: tuple[str, ...] = ()
    config_file: Path | None = None
    rate: float | None = None  # None: as fast as possible
    start_s: float | None = None
    end_s: float | None = None
    out: Path | None = None
    logs_root: Path = Path("logs")
    signing_key: Path | None = None  # None: the recorded signing.key_file, if it is there
    reuse_merges: bool = False  # take recorded merge solves whose inputs match (--fast)
    from_frames: bool = False  # with reuse_merges: parse the frames, not /swarm/inputs


@dataclass(frozen=True)
class ReplayResult:
    out_log: Path
    build: WorldBuild
    stats: ReplayStats
    what_if: bool  # settings differ from the recorded ones
    reproduced: bool | None  # final world bit-identical to the recorded one (None: none recorded)
    difference: str = ""
    ignored_settings: tuple[str, ...] = field(default=())
    what_if_diff: WhatIfDiff | None = None  # a what-if against the recorded final world
    versions_recorded: int = 0  # world versions the log holds a cut for
    versions_checked: int = 0  # of those, rebuilt and compared by digest
    versions_differ: tuple[int, ...] = ()  # versions whose digest differs
    version_problems: tuple[str, ...] = ()  # cuts the replay could not reproduce
    wall_s: float = 0.0  # the whole replay: feeding, every version, the final build
    merges_reused: int = 0  # merges answered from the log (their inputs matched bit for bit)
    merges_solved: int = 0  # merges solved again (not asked to reuse, or no recorded match)
    events_folded: int = 0  # from_inputs: the recorded events folded into the records
    from_inputs: bool = False  # the versions were rebuilt from the log's /swarm/inputs
    inputs_note: str = ""  # --fast, from the frames: why the recorded inputs were not used

    @property
    def speedup(self) -> float:
        """Recorded seconds replayed per wall second of the whole replay."""
        return self.stats.recorded_s / self.wall_s if self.wall_s > 0 else 0.0

    def __str__(self) -> str:
        w = self.build.world
        head = str(self.stats)
        if self.from_inputs:
            head = (f"replayed {self.events_folded} recorded events of "
                    f"{len(self.build.world.drones)} drones from /swarm/inputs (no MAVLink "
                    f"parsed again): {self.stats.recorded_s:.1f} s of flight\n"
                    f"frames, signatures and adapters taken from the log as recorded "
                    f"(--fast --frames checks them too)")
        elif self.inputs_note:
            head += f"\nrecorded world inputs not used: {self.inputs_note}"
        lines = [head,
                 f"whole replay (every version and the final build): {self.wall_s:.2f} s, "
                 f"{self.speedup:.1f}x real time",
                 f"merges: {self.merges_reused} reused from the log (inputs matched bit for "
                 f"bit), {self.merges_solved} solved", f"new log: {self.out_log}"]
        if self.ignored_settings:
            lines.append("recorded settings this version does not know, ignored: "
                         + ", ".join(self.ignored_settings))
        lines += [f"world v{w.version}: {len(w.landmarks)} landmarks, {len(w.targets)} targets, "
                 f"faulty drones {w.faulty_drones or 'none'}"]
        if self.versions_recorded:
            if self.what_if:
                lines.append(f"{self.versions_checked} of {self.versions_recorded} recorded "
                             f"versions rebuilt at their recorded cuts (what-if: not compared)")
            elif not self.versions_differ and not self.version_problems:
                lines.append(f"every world version reproduced bit for bit: "
                             f"{self.versions_checked} of {self.versions_recorded}")
            else:
                lines.append(f"world versions DIFFER: {len(self.versions_differ)} of "
                             f"{self.versions_checked} compared differ (first: "
                             f"{self.versions_differ[:5]})"
                             + "".join(f"; {p}" for p in self.version_problems[:3]))
        if self.what_if:
            lines.append("what-if run (settings differ from the recording)")
            if self.what_if_diff is not None:
                lines.append(str(self.what_if_diff))
            else:
                lines.append("the log holds no final world model to compare with")
        elif self.reproduced is None:
            lines.append("the log holds no final world model to compare with")
        else:
            lines.append("final world model bit-identical to the recording" if self.reproduced
                         else f"final world model DIFFERS from the recording: {self.difference}")
        return "\n".join(lines)


@dataclass(frozen=True)
class _Recorded:
    """What a replay checks against, read from the log in one pass: the final world
    model (its exact JSON, and decoded), the frames per link it was built from, and the
    cut and decisions of every world version."""

    final_json: bytes | None = None
    final_world: WorldModel | None = None
    cut: dict[str, int] | None = None
    versions: tuple[VersionRecord, ...] = ()
    origin_event: tuple[GeoOrigin, int, int] | None = None  # the origin and its GPS event
    merges: dict[str, Solved] = field(default_factory=dict)  # key -> a merge it solved
    inputs: InputStreams | None = None  # /swarm/inputs put together (None: none read)
    inputs_problem: str = ""  # why they cannot be used (damaged, a gap)
    input_messages: tuple[tuple[int, bytes], ...] = ()  # (log time us, bytes), to copy
    merge_messages: tuple[tuple[int, bytes], ...] = ()  # likewise the merges read
    origin_message: tuple[int, bytes] | None = None  # and the origin's event
    origin_given: GeoOrigin | None = None  # the origin the live run's caller gave

    @property
    def final_version(self) -> VersionRecord | None:
        """The record of the final batch build (None: the run did not reach it)."""
        return next((v for v in self.versions if v.kind == "final"), None)


def _read_recorded(path: Path, merges: bool = False, inputs: bool = False) -> _Recorded:
    if path.suffix.lower() != ".mcap":
        return _Recorded()
    final = cut = None
    versions: list[VersionRecord] = []
    origin_event: tuple[GeoOrigin, int, int] | None = None
    solved: dict[str, Solved] = {}
    streams = InputStreams() if inputs else None
    problem = ""
    raw_inputs: list[tuple[int, bytes]] = []
    raw_merges: list[tuple[int, bytes]] = []
    origin_message: tuple[int, bytes] | None = None
    origin_given: GeoOrigin | None = None
    topics = [TOPIC_WORLD_FINAL, TOPIC_REPLAY_CUT, TOPIC_WORLD_VERSION, TOPIC_ORIGIN]
    with FlightLog(path) as log:
        for m in log.messages(topics + ([TOPIC_MERGE] if merges else [])
                              + ([TOPIC_INPUTS] if inputs else [])):
            if m.topic == TOPIC_INPUTS:
                if streams is not None and not problem:
                    try:
                        streams.add(m.decoded)
                        raw_inputs.append((m.time_us, m.data))
                    except ValueError as exc:
                        problem = f"message {streams.messages + 1} on {TOPIC_INPUTS}: {exc}"
            elif m.topic == TOPIC_MERGE:
                key, got = merge_from_json(m.decoded, path)
                solved[key] = got
                raw_merges.append((m.time_us, m.data))
            elif m.topic == TOPIC_WORLD_VERSION:
                versions.append(VersionRecord.from_json(m.decoded))
            elif m.topic == TOPIC_ORIGIN:
                o = m.decoded
                at = GeoOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_m"]))
                if o.get("given"):  # the caller gave it: the replay's supervisor is given
                    origin_given = at  # it too (and logs it as the live one did)
                else:
                    origin_event = (at, int(o["sysid"]), int(o["n_events"]))
                    origin_message = (m.time_us, m.data)
            elif m.topic == TOPIC_REPLAY_CUT:
                cut = m
            else:
                final = m
    return _Recorded(
        None if final is None else _world_bytes(final.decoded),
        None if final is None else world_from_json(final.decoded),
        None if cut is None else {str(k): int(v) for k, v in
                                  cut.decoded["rx_frames"].items()},
        tuple(versions), origin_event, solved, streams, problem, tuple(raw_inputs),
        tuple(raw_merges), origin_message, origin_given)


def _world_bytes(doc: dict[str, Any]) -> bytes:
    """A final world model's exact JSON (decoded) without its publication counter
    (`version` counts the snapshots published during the run, which a faster replay
    publishes fewer of)."""
    return json.dumps({k: v for k, v in doc.items() if k != "version"},
                      sort_keys=True).encode()


def _recorded(path: Path) -> tuple[dict[str, Any], GeoOrigin | None, dict[str, Any] | None]:
    """The recorded settings, the scenario's origin and the scenario (None: none)."""
    if path.suffix.lower() == ".tlog":
        return {}, None, None
    with FlightLog(path) as log:
        cfg = log.config()
        scen = log.attachments().get("scenario.json")
    origin = None
    scenario = json.loads(scen) if scen else None
    if isinstance(scenario, dict):
        o = scenario.get("origin")
        if o:
            origin = GeoOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o.get("alt_m", 0)))
    return cfg, origin, scenario if isinstance(scenario, dict) else None


def _out_path(req: ReplayRequest) -> Path:
    if req.out is not None:
        if req.out.exists():
            raise LogError(req.out, "exists; replay never overwrites a log")
        return req.out
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    folder = req.logs_root
    folder.mkdir(parents=True, exist_ok=True)
    out, n = folder / f"replay-{stamp}.mcap", 2
    while out.exists():
        out, n = folder / f"replay-{stamp}-{n}.mcap", n + 1
    return out


ReplayProgress = Callable[[float, str], None]  # (fraction done 0..1, what is being done)
_PROGRESS_EVERY_S = 0.5


@contextlib.asynccontextmanager
async def _reporting(progress: ReplayProgress | None, sup: SwarmSupervisor,
                     plan: ReplayPlan | None, log: Path) -> AsyncIterator[None]:
    """_report runs while the block does (nothing without `progress`)."""
    if progress is None:
        yield
        return
    span = None if plan else await asyncio.to_thread(_span_us, log)
    task = asyncio.create_task(_report(progress, sup, plan, span))
    try:
        yield
    finally:
        await cancel_all([task])


async def _report(progress: ReplayProgress, sup: SwarmSupervisor, plan: ReplayPlan | None,
                  span_us: tuple[int, int] | None) -> None:
    """Every _PROGRESS_EVERY_S: the share of the recorded versions rebuilt (the final
    build counted as one more step, so the fractions only grow), or (no versions to
    rebuild) of the log's time replayed."""
    while True:
        await asyncio.sleep(_PROGRESS_EVERY_S)
        if plan is not None and plan.records:
            n = len(plan.records)  # the final build is the (n + 1)th step
            done = min(len(sup.versions), n)
            progress(done / (n + 1), f"world version {done} of {n} rebuilt")
        elif span_us is not None and span_us[1] > span_us[0]:
            now = max((link.now_us() for link in sup.links.values()), default=span_us[0])
            frac = min(1.0, max(0.0, (now - span_us[0]) / (span_us[1] - span_us[0])))
            progress(frac, f"{(now - span_us[0]) / 1e6:.0f} s of "
                           f"{(span_us[1] - span_us[0]) / 1e6:.0f} s replayed")


def _span_us(path: Path) -> tuple[int, int] | None:
    """The log's span, only when a progress report needs it (a damaged log's span takes
    reading every message)."""
    if path.suffix.lower() != ".mcap":
        return None
    with FlightLog(path) as log:
        return log.span_us


async def replay(req: ReplayRequest, progress: ReplayProgress | None = None) -> ReplayResult:
    """Replay `req.log` through a fresh supervisor; see the module docstring. progress:
    called about twice a second from the event loop with the fraction done and what is
    being done, and once with 1.0 at the end."""
    if not req.log.exists():
        raise LogError(req.log, "no such file")
    recorded_cfg, origin, scenario = _recorded(req.log)
    # the fusion kernels load (from numba's cache) while the log is read: start-up, as the
    # imports are, not the rebuild of any version
    rec, _ = await asyncio.gather(
        asyncio.to_thread(_read_recorded, req.log, req.reuse_merges,
                          req.reuse_merges and not req.from_frames),
        asyncio.to_thread(warm_kernels))
    try:
        recorded, ignored = (SwarmSettings.from_dict_lenient(recorded_cfg) if recorded_cfg
                             else (SwarmSettings(), []))
    except ConfigError as exc:
        raise LogError(req.log, f"recorded configuration does not load: {exc}") from exc
    settings = (settings_from(req.config_file, req.overrides) if req.config_file
                else recorded.override(req.overrides))
    what_if = settings.as_dict() != recorded.as_dict()
    whole = req.start_s is None and req.end_s is None
    # the final batch build is not a streaming version: it is compared on its own below
    recorded_versions = [v for v in rec.versions if v.kind != "final"]
    plan = ReplayPlan(recorded_versions) if whole and recorded_versions else None
    note = ""
    if req.reuse_merges:
        note = _inputs_unusable(req, rec, plan, settings, recorded, whole)
    from_inputs = req.reuse_merges and not note
    names = recorded_links(req.log)
    if not names and not from_inputs:  # (a log a replay from the inputs wrote has none)
        raise LogError(req.log, "holds no recorded MAVLink frames to replay"
                       + (f", and its recorded world inputs cannot be used: {note}"
                          if note else ""))
    urls = [f"feed://link{i}" for i in range(max(1, len(names)))]
    # (no frame is verified on a replay from the inputs: no key, and no warning about one)
    key = None if from_inputs else await _replay_key(req, settings)
    check_range(req.log, req.start_s, req.end_s)  # before anything is written
    out = _out_path(req)
    final_rec = rec.final_version
    if rec.origin_given is not None:  # what the live run was given, not the scenario's
        origin = rec.origin_given
    folded = 0
    t0 = time.perf_counter()
    # the new log carries the scenario and the origin's event, so it replays as this one
    with FlightRecorder(out, config=settings.as_dict(), name="replay",
                        scenario=scenario) as recorder:
        async with SwarmSupervisor.from_settings(urls, settings, origin=origin,
                                                 recorder=recorder, signing_key=key,
                                                 replay_plan=plan,
                                                 origin_event=rec.origin_event,
                                                 recorded_merges=rec.merges,
                                                 record_inputs=not from_inputs,
                                                 log_reused_merges=False) as sup, \
                _reporting(progress, sup, plan, req.log):
            # the new log holds the merges it reuses (and on a replay from the inputs,
            # those) as read, so it replays --fast in turn
            if rec.origin_message is not None:
                recorder.write_json_bytes(TOPIC_ORIGIN, *rec.origin_message)
            for t_us, data in rec.merge_messages:
                recorder.write_json_bytes(TOPIC_MERGE, t_us, data, SCHEMA_MERGE)
            if from_inputs:
                assert plan is not None and rec.inputs is not None and final_rec is not None
                for t_us, data in rec.input_messages:
                    recorder.write_json_bytes(TOPIC_INPUTS, t_us, data, SCHEMA_INPUTS)
                stops = [(v.cut_us, v.events) for v in plan.records]
                folded = await sup.fold_recorded(
                    rec.inputs.events, [*stops, (final_rec.cut_us, final_rec.events)])
                stats = _input_stats(rec.inputs, time.perf_counter() - t0)
            else:
                links = {name: sup.links[url] for name, url in zip(names, urls, strict=True)}
                stats = await replay_frames(req.log, links, rate=req.rate,
                                            start_s=req.start_s, end_s=req.end_s,
                                            max_frames_per_link=rec.cut)
            await sup.drain(timeout_s=600.0)  # versions are rebuilt meanwhile: be patient
            problems = await sup.replayed_versions()
            if progress is not None:
                progress(len(plan.records) / (len(plan.records) + 1) if plan else 1.0,
                         "the final world model")
            build = await sup.final_build()
            rebuilt = {v.version: v.digest for v in sup.versions}
    if progress is not None:
        progress(1.0, "done")
    wall_s = time.perf_counter() - t0
    checked = [v for v in (plan.records if plan else []) if v.version in rebuilt]
    differ = tuple(v.version for v in checked if v.digest != rebuilt[v.version])
    reproduced: bool | None = None
    difference = ""
    if not what_if and whole:
        old = rec.final_json
        if old is not None:  # what final_build() wrote to the new log, as it reads back
            new = (_world_bytes(json.loads(sup.final_world_json)) if sup.final_world_json
                   else None)
            reproduced = old == new
            if not reproduced:
                difference = _first_difference(old, new)
        if differ or problems:
            reproduced = False
            difference = difference or (f"world versions {list(differ[:5])} differ"
                                        if differ else problems[0])
    diff = None
    if what_if:
        old_world = rec.final_world
        if old_world is not None:
            diff = whatif_diff(old_world, build.world, recorded.as_dict(), settings.as_dict())
    return ReplayResult(out, build, stats, what_if, reproduced, difference, tuple(ignored),
                        diff, versions_recorded=len(recorded_versions),
                        versions_checked=len(checked),
                        versions_differ=() if what_if else differ,
                        version_problems=tuple(problems), wall_s=wall_s,
                        merges_reused=sup.merge_log.reused, merges_solved=sup.merge_log.solved,
                        events_folded=folded, from_inputs=from_inputs, inputs_note=note)


def _inputs_unusable(req: ReplayRequest, rec: _Recorded, plan: ReplayPlan | None,
                     settings: SwarmSettings, recorded: SwarmSettings, whole: bool) -> str:
    """Why a --fast replay cannot rebuild from the recorded inputs ("" when it can). A
    what-if can, unless it changes what turns frames into events: the adapter's or the
    signing settings (the local maps, fusion and versions are rebuilt from the events)."""
    final = rec.final_version
    if req.from_frames:
        return "asked to parse the frames (--frames)"
    if req.signing_key is not None:
        return "--signing-key asks for the frames' signatures to be verified"
    for name in ("adapter", "signing"):
        if getattr(settings, name) != getattr(recorded, name):
            return (f"a what-if on the {name} settings, which decide the events: replayed "
                    f"from the frames")
    if not whole or req.rate is not None:
        return "a part of the flight, or paced: replayed from the frames"
    if rec.inputs_problem:
        return rec.inputs_problem
    if rec.inputs is None or not rec.inputs.messages:
        return (f"the log has no {TOPIC_INPUTS} (a .tlog, or recorded by an older "
                f"droneswarm)")
    if plan is None or final is None or rec.final_json is None:
        return "the log holds no recorded versions or no final world model"
    for v in [*plan.records, final]:
        if missing := rec.inputs.covers(v.events):
            return f"version {v.version}: {missing} (a log cut short?)"
    return ""


def _input_stats(inputs: InputStreams, wall_s: float) -> ReplayStats:
    """The span of receipt time the recorded events cover, as a frame replay reports it."""
    first: int | None = None
    last: int | None = None
    for evs in inputs.events.values():
        for ev in evs:
            if (t := getattr(ev, "rx_time_us", None)) is not None:
                first = t if first is None else min(first, t)
                break
        for ev in reversed(evs):
            if (t := getattr(ev, "rx_time_us", None)) is not None:
                last = t if last is None else max(last, t)
                break
    return ReplayStats(first_us=first, last_us=last, wall_s=wall_s)


async def _replay_key(req: ReplayRequest, settings: SwarmSettings) -> bytes | None:
    """The key the recorded frames are verified with, as they were live: --signing-key, or
    the recorded key file while it still exists (else unverified, with a warning)."""
    if req.signing_key is not None:
        return (await asyncio.to_thread(load_key_file, req.signing_key)).key
    recorded = settings.signing.key_file
    if not recorded:
        return None
    if not await asyncio.to_thread(Path(recorded).exists):
        log.warning("the flight was signed with %s, which is gone: its frames are replayed "
                    "without verifying signatures (give --signing-key FILE)", recorded)
        return None
    return (await asyncio.to_thread(load_key_file, recorded)).key


def _first_difference(a: bytes, b: bytes | None) -> str:
    if b is None:
        return "the replay wrote no final world model"
    return first_difference(json.loads(a), json.loads(b), "world") or "bytes differ"
