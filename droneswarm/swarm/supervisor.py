"""SwarmSupervisor: adapters in, world models out, missions back to the drones.

An async context manager that opens one link per URL, finds the vehicles on each link
(one adapter per sysid), folds every adapter event into that drone's DroneRecord, and
publishes immutable WorldModel snapshots built in a worker thread, one build at a time: a
slow build never stalls telemetry ingest, it only delays the next snapshot. Every stage
is recorded when a FlightRecorder is given: raw frames (the link tap), poses, GPS fixes,
detections, world models and how each was cut (TOPIC_WORLD_VERSION), every pose-graph
merge solved with the key of its inputs (TOPIC_MERGE: a replay may reuse it), events.

Versions (`supervisor.streaming`, the default): cut every `world_interval_s` of receipt
time (droneswarm.world.versions.CutGrid) and built incrementally by a WorldStream (new
contributions only; a full robust batch merge every `merge_interval_s` in its own thread,
folded by that thread up to the first version after it finishes (`merge_advance`),
adopted by the first version after that, and running at most `merge_duty` of the time:
droneswarm.swarm.merge_budget). With streaming off, every version is
`build_world` of everything so far (the batch path, kept to measure against).

The same supervisor runs live and on replay: for replay, pass `feed://` URLs, feed the
recorded bytes, and give the recorded versions as `replay_plan`: every version is then
rebuilt from the same cut with the same decisions, and `final_build()` (always
`build_world` of the whole set) is a pure function of those bytes.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import logging
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from droneswarm.aio import cancel_all
from droneswarm.errors import ConfigError, DroneswarmError
from droneswarm.geo import GeoOrigin
from droneswarm.logs import FlightRecorder
from droneswarm.logs.exactjson import dumps as exact_dumps
from droneswarm.logs.inputcodec import SCHEMA_INPUTS, TOPIC_INPUTS, inputs_doc
from droneswarm.logs.mergecodec import SCHEMA_MERGE, TOPIC_MERGE, merge_to_json
from droneswarm.mavlink.adapter import AdapterConfig, DroneAdapter
from droneswarm.mavlink.events import (
    Event,
    GlobalPositionEvent,
    LinkEvent,
    Observation,
    PoseEvent,
    SecurityEvent,
)
from droneswarm.mavlink.signing import SigningConfig
from droneswarm.mavlink.transport import MavlinkLink, open_link
from droneswarm.swarm.merge_budget import MergeBudget
from droneswarm.world import WorldModel
from droneswarm.world.build import BuildSettings, MergeRunner, WorldBuild, _direct, build_world
from droneswarm.world.mergelog import MergeLog, Solved
from droneswarm.world.records import Counted, DroneInputs, DroneRecord
from droneswarm.world.stream import WorldStream
from droneswarm.world.versions import (
    TOPIC_WORLD_VERSION,
    CutGrid,
    ReplayPlan,
    VersionRecord,
    VersionRecordError,
)

log = logging.getLogger(__name__)

TOPIC_WORLD_FINAL = "/swarm/world_final"  # the world model of everything a run received
TOPIC_REPLAY_CUT = "/swarm/replay_cut"  # frames per link that world model is built from
TOPIC_SECURITY = "/swarm/security"  # every SecurityEvent of every link, as JSON
TOPIC_ORIGIN = "/swarm/origin"  # the world origin taken from a GPS event, and which event
_LINE_MARGIN_S = 0.002  # the world loop wakes this long after a grid line has passed
_ADVANCES_MAX = 3  # a pending merge is advanced at most this many times, then adopted


class SupervisorError(DroneswarmError):
    """The swarm could not be brought up or a swarm-wide step failed."""


@dataclass(frozen=True)
class SupervisorConfig:
    """The supervisor's own section: cadence of world builds, queues, timeouts."""

    world_interval_s: float = 0.2  # versions cut every this much receipt time
    streaming: bool = True  # incremental versions (False: a batch build per version)
    merge_interval_s: float = 2.0  # a background batch merge at most this often (streaming)
    # the share of wall time background merges may run (droneswarm.swarm.merge_budget:
    # the next starts no sooner than the last one's span / merge_duty; 1: back to back)
    merge_duty: float = 0.3
    # a finished merge is first folded up to the next version's inputs in the merge thread
    # and adopted when that is done (droneswarm.world.stream; False: the adopting version
    # folds everything since the merge's cut itself)
    merge_advance: bool = True
    # when the quarantined set changes, the target trackers are rebuilt in a thread of
    # their own and taken by a later version (False: by the version that saw the change)
    retrack_background: bool = True
    cut_wait_s: float = 1.0  # at a cut, wait at most this long for queued events before it
    merge_process: bool = True  # GTSAM solves of the background merge in their own process
    # that process's niceness above the supervisor's: where they share a core, the links
    # and the world versions come first and the merge takes what is left (0: same)
    merge_nice: int = 10
    # a solve in that process that has not answered within max(merge_timeout_s,
    # merge_timeout_factor x the longest solve so far) is stopped and counts as a failed
    # merge (the world keeps the last merge that solved; the next solve gets a new
    # process); 0: no timeout
    merge_timeout_s: float = 60.0
    merge_timeout_factor: float = 10.0
    # a tag key's new observations wait for the ledger until they are this fraction of its
    # rows (droneswarm.world.stream.TagBatches; 0: every one at the next version)
    tag_batch_fraction: float = 0.1
    discover_timeout_s: float = 15.0  # wait for every expected drone's first HEARTBEAT
    event_queue_size: int = 500_000  # per drone; overflow is counted, never silent
    pose_log_interval_us: int = 200_000  # decoded pose channels at 5 Hz

    def __post_init__(self) -> None:
        for name in ("world_interval_s", "discover_timeout_s", "merge_interval_s", "cut_wait_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"supervisor.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.tag_batch_fraction < 1.0:
            raise ConfigError(f"supervisor.tag_batch_fraction must be in [0, 1), got "
                              f"{self.tag_batch_fraction}")
        if not 0 <= self.merge_nice <= 19:
            raise ConfigError(f"supervisor.merge_nice must be in 0..19, got {self.merge_nice}")
        if not self.merge_timeout_s >= 0:
            raise ConfigError(f"supervisor.merge_timeout_s must be >= 0 (0: none), got "
                              f"{self.merge_timeout_s}")
        if not self.merge_timeout_factor >= 1:
            raise ConfigError(f"supervisor.merge_timeout_factor must be >= 1, got "
                              f"{self.merge_timeout_factor}")
        if not 0.0 < self.merge_duty <= 1.0:
            raise ConfigError(f"supervisor.merge_duty must be in (0, 1], got {self.merge_duty}")
        if self.event_queue_size < 1:
            raise ConfigError(f"supervisor.event_queue_size must be >= 1, got "
                              f"{self.event_queue_size}")


def _build(inputs: dict[int, DroneInputs], origin: GeoOrigin, build: BuildSettings,
           version: int, run_merge: MergeRunner = _direct) -> WorldBuild:
    return build_world(inputs, origin=origin, fusion_config=build.fusion,
                       mapping_config=build.mapping, config=build.world, version=version,
                       run_merge=run_merge)


def _stream_step(stream: WorldStream, inputs: dict[int, DroneInputs], origin: GeoOrigin,
                 version: int, adopt: bool, start_merge: bool, sync: bool = False,
                 advance: bool = False, retrack: bool = False) -> WorldBuild:
    stream.origin = origin
    return stream.step(inputs, version=version, adopt=adopt, start_merge=start_merge,
                       sync_merge=sync, advance=advance, retrack=retrack)


class SwarmSupervisor:
    """See the module docstring. `origin` fixes the world frame; without it the first GPS
    fix of any drone does (a GPS-less swarm uses the first drone's frame).

    Its own section is `config`; `build` (world, fusion, mapping) goes to the world
    builds and `adapter` to every DroneAdapter. With a SwarmSettings tree at hand use
    `SwarmSupervisor.from_settings(urls, settings, ...)`.
    """

    def __init__(
        self,
        urls: Sequence[str],
        config: SupervisorConfig | None = None,
        *,
        build: BuildSettings | None = None,
        adapter: AdapterConfig | None = None,
        origin: GeoOrigin | None = None,
        recorder: FlightRecorder | None = None,
        signing_key: bytes | SigningConfig | None = None,
        expected_sysids: Sequence[int] | None = None,
        replay_plan: ReplayPlan | None = None,
        origin_event: tuple[GeoOrigin, int, int] | None = None,
        recorded_merges: Mapping[str, Solved] | None = None,
        record_inputs: bool = True,
        log_reused_merges: bool = True,
    ) -> None:
        if isinstance(urls, str) or not all(isinstance(u, str) for u in urls):
            raise SupervisorError(f"urls must be a list of URL strings, got {urls!r}")
        if not urls:
            raise SupervisorError("no MAVLink URLs to connect to")
        if origin is not None and not isinstance(origin, GeoOrigin):
            raise SupervisorError(
                f"origin must be a droneswarm.geo.GeoOrigin(lat_deg, lon_deg, alt_m) or None, "
                f"got {type(origin).__name__}")
        for name, value, cls in (("config", config, SupervisorConfig),
                                 ("build", build, BuildSettings),
                                 ("adapter", adapter, AdapterConfig)):
            if value is not None and not isinstance(value, cls):
                raise SupervisorError(f"{name} must be a {cls.__name__}, got "
                                      f"{type(value).__name__}")
        self.urls = list(urls)
        self.config = config or SupervisorConfig()
        self.build_settings = build or BuildSettings()
        self.adapter_config = adapter or AdapterConfig()
        self.origin = origin
        # (sysid, its event count once folded) of the event the origin came from; None when
        # the caller gave the origin. A version uses the origin only if its inputs hold that
        # event, so the origin a version shows is a function of its inputs, live and on replay
        self._origin_at: tuple[int, int] | None = None
        if origin_event is not None and origin is None:  # a replay: the live run's choice
            self.origin, self._origin_at = origin_event[0], (origin_event[1], origin_event[2])
        # a caller-given origin goes to the log with the first event (the log's clock starts
        # there), marked "given": a replay takes it instead of the first GPS event's
        self._given_origin_unlogged = origin if recorder is not None else None
        self.recorder = recorder
        self.signing_key = signing_key
        self.expected_sysids = sorted(expected_sysids) if expected_sysids else None
        self.links: dict[str, MavlinkLink] = {}
        self.adapters: dict[int, DroneAdapter] = {}
        self.records: dict[int, DroneRecord] = {}
        self._stack = contextlib.AsyncExitStack()
        self._tasks: list[asyncio.Task[None]] = []
        self._executor: ThreadPoolExecutor | None = None
        self._version = 0
        self._latest: WorldBuild | None = None
        self._world_changed = asyncio.Condition()
        self._dirty = False
        self._build_lock = asyncio.Lock()
        self._new_drone = asyncio.Event()
        self._last_pose_log: dict[int, int] = {}
        self._faulty_logged: set[int] = set()
        self._unwatch: list[Callable[[], None]] = []
        self._subs: dict[int, Any] = {}
        self._ingest_tasks: dict[int, asyncio.Task[None]] = {}
        self._notifying: set[asyncio.Task[None]] = set()
        interval_us = max(1, int(round(self.config.world_interval_s * 1e6)))
        self._grid = CutGrid(interval_us)
        self._last_cut = -1  # the latest cut index built (or passed by an on-demand build)
        self._last_merge_us: int | None = None  # the cut the last merge started at
        self._merge_span_us: int | None = None  # the last adopted merge: start to adoption
        self._advances = 0  # of the pending merge
        self._advance_cut_us: int | None = None  # the cut of its last advance
        self._budget = MergeBudget(self.config.merge_interval_s, self.config.merge_duty)
        self._plan = replay_plan
        self._plan_ready = asyncio.Event()
        self._plan_problems: list[str] = []
        # every merge solved, for the log; on a replay given the recorded ones, reused
        self.merge_log = MergeLog(recorded_merges)
        self._stream: WorldStream | None = (
            WorldStream(GeoOrigin(0.0, 0.0, 0.0), self.build_settings,
                        merge_process=self.config.merge_process,
                        merge_nice=self.config.merge_nice,
                        merge_timeout_s=self.config.merge_timeout_s or None,
                        merge_timeout_factor=self.config.merge_timeout_factor,
                        tag_batch_fraction=self.config.tag_batch_fraction,
                        merge_log=self.merge_log,
                        # a replay rebuilds the trackers as the recorded run did
                        background_retrack=(self.config.retrack_background
                                            if replay_plan is None else
                                            any(r.background_retrack
                                                for r in replay_plan.records)))
            if self.config.streaming else None)
        self.versions: list[VersionRecord] = []  # how each published version was cut
        # every folded event goes to the log's /swarm/inputs with the version that holds it
        # (droneswarm.logs.inputcodec), so `replay --fast` need not parse the frames again
        self._record_inputs = record_inputs and recorder is not None
        # per drone, its folded events not written yet (a record's first n_events - len of
        # them are in the log)
        self._inputs_buf: dict[int, list[Event | Counted]] = {}
        self._clock_us = 0  # a replay from recorded inputs: the latest cut fed (no links)
        self._log_reused_merges = log_reused_merges  # False: the caller copies them
        self.final_world_json: bytes | None = None  # final_build()'s world, exact JSON

    @classmethod
    def from_settings(cls, urls: Sequence[str], settings: Any, **kw: Any) -> SwarmSupervisor:
        """A supervisor configured from a SwarmSettings tree (its supervisor, build and
        adapter sections)."""
        return cls(urls, settings.supervisor, build=settings.build, adapter=settings.adapter,
                   **kw)

    # ---- lifecycle ------------------------------------------------------------------------
    async def __aenter__(self) -> SwarmSupervisor:
        try:
            sinks = None if self.recorder is None else self.recorder.raw_sink
            for url in self.urls:
                link = await self._stack.enter_async_context(
                    open_link(url, signing_key=self.signing_key, raw_sinks=sinks,
                              warn_unsigned=False)  # said once below, for all links
                )
                self.links[url] = link
                self._watch(link)  # before any await: no frame may pass unwatched
            live = [u for u, lk in self.links.items() if lk.url.is_live]
            if live and self.signing_key is None:
                msg = (f"MAVLink signing is OFF on {', '.join(live)}: anyone who can reach "
                       "them can command the vehicles")
                log.warning(msg)
                if self.recorder is not None:
                    self.recorder.write_log(self._now_us(), "warning", "supervisor", msg)
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="world")
            self._spawn(self._plan_loop() if self._plan is not None else self._world_loop(),
                        "world builds")
        except BaseException:
            await self.aclose()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await cancel_all(self._tasks)
        for unwatch in self._unwatch:
            unwatch()
        self._unwatch.clear()
        await self._stack.aclose()
        # off the loop: they wait for the merge process to stop and a build to end
        if self._stream is not None:  # first: a build waiting on a merge then ends
            await asyncio.to_thread(self._stream.close)
        if self._executor is not None:
            executor, self._executor = self._executor, None
            await asyncio.to_thread(executor.shutdown, wait=True, cancel_futures=True)

    def _spawn(self, coro: Any, name: str) -> None:
        task = asyncio.create_task(coro, name=name)
        task.add_done_callback(self._task_done)
        self._tasks.append(task)

    def _task_done(self, task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None:
            log.error("supervisor task %s failed: %r", task.get_name(), task.exception())

    # ---- vehicles ---------------------------------------------------------------------------
    def _watch(self, link: MavlinkLink) -> None:
        """Attach an adapter to each vehicle on `link` at its first HEARTBEAT, synchronously.

        Attaching inside the link's receive path (not in a task woken later) makes the
        adapter see exactly the frames after that HEARTBEAT, live and on replay alike, so
        a replayed run numbers the same observations the same way.
        """

        def on_message(msg: Any, _t: int) -> None:
            sysid = msg.get_srcSystem()
            if (
                msg.get_msgId() == 0
                and sysid not in self.adapters
                and sysid in link.sysids_seen()
                and (self.expected_sysids is None or sysid in self.expected_sysids)
            ):
                self._attach(link, sysid)

        self._unwatch.append(link.listen(None, on_message))
        self._unwatch.append(link.listen_security(None, self._on_security))

    def _on_security(self, ev: SecurityEvent) -> None:
        """Every link's SecurityEvents (any claimed sysid) go to the log."""
        rec = self.recorder
        if rec is None:
            return
        rec.write_log(ev.rx_time_us, "warning", "security",
                      f"drone {ev.sysid}: {ev.reason} (#{ev.count}) on {ev.link}: {ev.detail}")
        rec.write_json(TOPIC_SECURITY, ev.rx_time_us, {
            "sysid": ev.sysid, "reason": ev.reason, "count": ev.count, "detail": ev.detail,
            "link": ev.link}, "droneswarm.Json")  # fmt: skip

    def _attach(self, link: MavlinkLink, sysid: int) -> None:
        adapter = DroneAdapter(link, sysid, config=self.adapter_config)
        sub = adapter.events(maxsize=self.config.event_queue_size)
        adapter.attach()  # synchronously: we are inside the dispatch of its first HEARTBEAT
        self._stack.push_async_exit(adapter)
        self.adapters[sysid] = adapter
        record = self._add_record(sysid)
        self._subs[sysid] = sub
        self._spawn(self._ingest(sysid, record, sub), f"ingest {sysid}")
        self._ingest_tasks[sysid] = self._tasks[-1]
        self._log_event(link.now_us(), "info", f"drone {sysid} connected on {link.url}")
        self._new_drone.set()

    async def wait_for_drones(
        self, n: int | None = None, *, timeout_s: float | None = None
    ) -> list[int]:
        """Wait until n drones (default: the expected ones, else 1) have adapters."""
        want = n if n is not None else (len(self.expected_sysids) if self.expected_sysids else 1)
        timeout = self.config.discover_timeout_s if timeout_s is None else timeout_s
        try:
            async with asyncio.timeout(timeout):
                while len(self.adapters) < want:
                    self._new_drone.clear()
                    await self._new_drone.wait()
        except TimeoutError:
            raise SupervisorError(
                f"only {len(self.adapters)} of {want} drones answered within {timeout:g} s "
                f"(seen: {sorted(self.adapters)}) on {', '.join(self.urls)}"
            ) from None
        return sorted(self.adapters)

    def _add_record(self, sysid: int) -> DroneRecord:
        record = DroneRecord(sysid, self.build_settings.mapping, self.origin)
        self.records[sysid] = record
        self._inputs_buf[sysid] = []
        if self._plan is not None:
            self._plan_step(record)  # versions recorded at 0 events of this drone
        return record

    # ---- ingest -----------------------------------------------------------------------------
    async def _ingest(self, sysid: int, record: DroneRecord, sub: Any) -> None:
        async with sub:
            async for ev in sub:
                self._on_event(sysid, record, ev)

    def _on_event(self, sysid: int, record: DroneRecord, ev: Event | Counted,
                  taps: bool = True) -> None:
        if self._record_inputs:
            self._inputs_buf[sysid].append(ev)
        if (o := self._given_origin_unlogged) is not None:
            self._given_origin_unlogged = None
            assert self.recorder is not None  # only set with one
            self.recorder.write_json(TOPIC_ORIGIN, self._now_us(), {
                "lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_m": o.alt_m, "given": True},
                "droneswarm.Json")
        if self.origin is None and isinstance(ev, GlobalPositionEvent):
            self.origin = GeoOrigin(ev.lat_deg, ev.lon_deg, ev.alt_m)
            self._origin_at = (sysid, record.n_events + 1)
            if self.recorder is not None:  # replay takes it from here: which drone's GPS
                # event comes first can differ between a run and its replay
                self.recorder.write_json(TOPIC_ORIGIN, self._now_us(), {
                    "lat_deg": ev.lat_deg, "lon_deg": ev.lon_deg, "alt_m": ev.alt_m,
                    "sysid": sysid, "n_events": record.n_events + 1}, "droneswarm.Json")
            for r in self.records.values():
                r.origin = self.origin
        plan = self._plan
        if plan is None and self._stream is not None:
            self._grid.before_event(record, getattr(ev, "rx_time_us", None))
        try:
            record.on_event(ev)
        except DroneswarmError as exc:  # a bad sample from one drone is counted, not fatal
            self._log_event(self._now_us(), "warning", f"drone {sysid}: {exc}")
            return
        finally:
            if plan is not None:
                self._plan_step(record)
        self._dirty = True
        rec = self.recorder
        if rec is None or not taps:
            return
        if isinstance(ev, PoseEvent):
            last = self._last_pose_log.get(sysid, -(10**18))
            if ev.time_us - last >= self.config.pose_log_interval_us:
                self._last_pose_log[sysid] = ev.time_us
                rec.write_pose(sysid, ev.rx_time_us, ev.position_ned_m, ev.yaw_rad,
                               f"drone{sysid}_local")
        elif isinstance(ev, GlobalPositionEvent):
            if ev.lat_deg or ev.lon_deg:  # lat = lon = 0: no fix yet (no line to Null Island)
                rec.write_location_fix(sysid, ev.rx_time_us, ev.lat_deg, ev.lon_deg, ev.alt_m)
        elif isinstance(ev, Observation):  # receipt time; the vehicle's is in the message
            rec.write_detection(self._now_us(), ev)
        elif isinstance(ev, LinkEvent):
            level = "info" if ev.up else "warning"
            what = "link restored" if ev.up else "link lost"
            rec.write_log(ev.rx_time_us, level, "link", f"drone {sysid}: {what} ({ev.reason})")

    def _log_event(self, time_us: int, level: str, message: str) -> None:
        log.info(message)
        if self.recorder is not None:
            self.recorder.write_log(time_us, level, "supervisor", message)

    async def drain(self, timeout_s: float = 30.0) -> None:
        """Wait until every drone's event queue is empty (after replay feeding ends)."""
        async with asyncio.timeout(timeout_s):
            # queues are filled synchronously by feed(); no event says "empty": yield and look
            while any(len(sub) for sub in self._subs.values()):  # noqa: ASYNC110
                await asyncio.sleep(0)

    # ---- world models -----------------------------------------------------------------------
    def inputs(self) -> dict[int, DroneInputs]:
        """An immutable copy of every drone's contributions (cheap; taken in the loop)."""
        return {s: self.records[s].inputs() for s in sorted(self.records)}

    def _origin_of(self, inputs: dict[int, DroneInputs]) -> GeoOrigin:
        """The world origin a version of `inputs` is built with: the given or first GPS
        origin once the event it came from is among the inputs, else (0, 0, 0). Without
        this a version cut before that event, but built after it arrived, showed the
        origin live and not on replay (or the other way round)."""
        at = self._origin_at
        held = at is None or (at[0] in inputs and inputs[at[0]].n_events >= at[1])
        return self.origin if self.origin is not None and held else GeoOrigin(0.0, 0.0, 0.0)

    def _now_us(self) -> int:
        return max(max((link.now_us() for link in self.links.values()), default=0),
                   self._clock_us)

    async def build_now(self) -> WorldBuild:
        """Build and publish a world model from everything received so far, merged now
        (streaming: a version that merges its own inputs, as a batch build; the periodic
        versions in between stay cheap). What planners act on."""
        if self._plan is not None:
            raise SupervisorError("build_now() on a replay: the recorded versions are rebuilt "
                                  "by the replay itself")
        if self._stream is None:
            return await self._batch_version()
        inputs = self.inputs()
        now = self._now_us()
        self._last_cut = max(self._last_cut, self._grid.index_of(now) - 1)
        return await self._stream_version(inputs, now, "now", sync=True)

    async def _batch_version(self, kind: str = "batch") -> WorldBuild:
        async with self._build_lock:
            inputs = self.inputs()
            origin = self._origin_of(inputs)
            self._version += 1
            version = self._version
            self._dirty = False
            loop = asyncio.get_running_loop()
            try:
                build = await loop.run_in_executor(
                    self._executor, _build, inputs, origin, self.build_settings, version,
                    self.merge_log.wrap(_direct))
            except Exception:
                self._version -= 1  # as in _stream_version: nothing recorded under it
                raise
            self._record_version(VersionRecord(
                version, self._now_us(), kind, _counts(inputs), False, None, ""), build)
            self._publish(build)
            return build

    async def _stream_version(self, inputs: dict[int, DroneInputs], cut_us: int, kind: str,
                              decided: VersionRecord | None = None, sync: bool = False
                              ) -> WorldBuild:
        """One streaming version of `inputs` (each drone's copy at the cut). Live, the
        merge decisions are taken here from the merge thread's state; on replay they are
        the recorded ones (`decided`)."""
        stream = self._stream
        assert stream is not None
        async with self._build_lock:
            self._version += 1
            version = self._version
            self._dirty = False
            advance: int | None = None
            retrack: int | None = None
            if decided is not None:
                if decided.version != version:
                    raise SupervisorError(f"replay rebuilds version {version}, the record "
                                          f"says {decided.version}")
                start, adopt, sync = decided.start_merge, decided.adopt, decided.sync
                advance, retrack = decided.advance, decided.retrack
            elif sync:
                start, adopt = False, None
            else:
                adopt = None
                if stream.merge_done:
                    # advance a finished merge first; again (from that advance) while the
                    # last advance took more than two versions, at most _ADVANCES_MAX times
                    late = (self._advance_cut_us is not None and cut_us - self._advance_cut_us
                            > 2 * self._grid.interval_us)
                    if self.config.merge_advance and (
                            not stream.merge_advanced
                            or (late and self._advances < _ADVANCES_MAX)):
                        advance = stream.merge_version
                    else:
                        adopt = stream.merge_version
                if adopt is not None and self._last_merge_us is not None:
                    self._merge_span_us = max(0, cut_us - self._last_merge_us)
                idle = adopt is not None or not stream.merge_pending
                due = self._budget.due(cut_us, self._last_merge_us, self._merge_span_us)
                start = idle and due and bool(inputs)
                if adopt is None and stream.retrack_done:  # (an adoption replaces them)
                    retrack = stream.retrack_version
            for what, u in (("adopts", adopt), ("advances", advance)):
                if u is not None and u != stream.merge_version:
                    raise SupervisorError(f"version {version} {what} the merge of version "
                                          f"{u}, the pending one is {stream.merge_version}")
            if retrack is not None and retrack != stream.retrack_version:
                raise SupervisorError(f"version {version} takes the trackers rebuilt at "
                                      f"version {retrack}, the pending rebuild is from "
                                      f"{stream.retrack_version}")
            if start or sync:
                self._last_merge_us = cut_us
            if advance is not None:
                self._advances += 1
                self._advance_cut_us = cut_us
            if adopt is not None or sync:
                self._advances, self._advance_cut_us = 0, None
            origin = self._origin_of(inputs)
            loop = asyncio.get_running_loop()
            try:
                build = await loop.run_in_executor(
                    self._executor, _stream_step, stream, inputs, origin, version,
                    adopt is not None, start, sync, advance is not None, retrack is not None)
            except Exception:
                # nothing is recorded under this number: the next version takes it, so the
                # log's versions stay numbered as a replay rebuilds them (a gap stopped
                # the replay of the whole flight at the failed version)
                self._version -= 1
                raise
            self._record_version(VersionRecord(
                version, cut_us, kind, _counts(inputs), start, adopt, "", sync, advance,
                retrack, stream.background_retrack), build)
            self._publish(build)
            return build

    def _record_version(self, rec: VersionRecord, build: WorldBuild) -> None:
        merges = self.merge_log.drain()  # finished since the last version (any thread)
        if self.recorder is not None:
            for m in merges:
                if self._log_reused_merges or not m.reused:
                    self.recorder.write_json(TOPIC_MERGE, rec.cut_us, merge_to_json(m),
                                             SCHEMA_MERGE)
            rec = replace(rec, digest=world_digest(build.world))
            self.recorder.write_json(TOPIC_WORLD_VERSION, rec.cut_us, rec.to_json(),
                                     "droneswarm.Json")
            if self._record_inputs:
                self._write_inputs(rec)
        self.versions.append(rec)

    def _write_inputs(self, rec: VersionRecord) -> None:
        """The events of each drone that `rec` holds and no earlier message did."""
        assert self.recorder is not None
        slices = []
        for s, n in rec.events:
            buf = self._inputs_buf[s]
            start = self.records[s].n_events - len(buf)  # events written so far
            if n > start:
                slices.append((s, start, buf[:n - start]))
                del buf[:n - start]
        if slices:
            self.recorder.write_json(TOPIC_INPUTS, rec.cut_us, inputs_doc(rec.version, slices),
                                     SCHEMA_INPUTS)

    async def fold_recorded(self, events: Mapping[int, Sequence[Event | Counted]],
                            stops: Sequence[tuple[int, Sequence[tuple[int, int]]]]) -> int:
        """A replay from recorded inputs (droneswarm.logs.inputcodec) instead of frames:
        fold each drone's recorded events into its record, stop by stop (each a version's
        cut_us and per-drone counts, in version order), yielding to the version rebuilds
        after each. No link, adapter or stage channel is involved. Returns the events
        folded; SupervisorError if a stop asks for more events than are recorded."""
        if self._plan is None:
            raise SupervisorError("fold_recorded() needs a replay plan (the recorded versions)")
        # every drone a version or the stream names has a record, as live from its first
        # HEARTBEAT (a drone may be in a version with no event yet)
        for s in sorted({*events, *(s for _, counts in stops for s, _ in counts)}):
            if s not in self.records:
                self._add_record(s)
        done = {s: 0 for s in self.records}
        folded = 0
        for cut_us, counts in stops:
            self._clock_us = max(self._clock_us, cut_us)  # what the log's messages are timed by
            for s, n in counts:
                have = events.get(s, ())
                if n > len(have):
                    raise SupervisorError(f"drone {s}: a version holds {n} events, the log "
                                          f"recorded {len(have)}")
                record = self.records[s]
                for i in range(done[s], n):
                    self._on_event(s, record, have[i], taps=False)
                folded += max(0, n - done[s])
                done[s] = max(done[s], n)
            await asyncio.sleep(0)  # the plan loop rebuilds what is complete
        return folded

    async def _cut_inputs(self, k: int) -> dict[int, DroneInputs]:
        """Every drone's copy at cut k: the grid's copy, or its record once the events
        it had queued before the cut line are folded (waited for up to cut_wait_s)."""
        out: dict[int, DroneInputs] = {}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.cut_wait_s
        for s in sorted(self.records):
            while True:
                snap = self._grid.at(s, k)
                if snap is not None:
                    out[s] = snap
                    break
                sub = self._subs.get(s)
                if sub is None or not len(sub) or loop.time() > deadline:
                    out[s] = self.records[s].inputs()
                    break
                await asyncio.sleep(0)  # its ingest task folds what is queued
        return out

    # ---- replay of recorded versions -------------------------------------------------------
    def _plan_step(self, record: DroneRecord) -> None:
        assert self._plan is not None
        try:
            if self._plan.after_event(record):
                self._plan_ready.set()
        except VersionRecordError as exc:
            self._plan_problems.append(str(exc))
            self._plan_ready.set()

    async def _plan_loop(self) -> None:
        """Rebuild the recorded versions in order, each once its cut is complete."""
        plan = self._plan
        assert plan is not None
        for rec in plan.records:
            while len(plan.snaps[rec.version]) < len(rec.events) and not self._plan_problems:
                self._plan_ready.clear()
                await self._plan_ready.wait()
            if self._plan_problems:
                return
            inputs = plan.snaps.pop(rec.version)
            try:
                if self._stream is not None and rec.kind != "batch":
                    await self._stream_version(inputs, rec.cut_us, rec.kind, rec)
                else:
                    await self._replay_batch(inputs, rec)
            except Exception as exc:  # a broken merge or build ends the replay, reported
                self._plan_problems.append(
                    f"version {rec.version}: could not be rebuilt: {type(exc).__name__}: {exc}")
                break
        self._plan_ready.set()

    async def _replay_batch(self, inputs: dict[int, DroneInputs], rec: VersionRecord) -> None:
        async with self._build_lock:
            self._version += 1
            loop = asyncio.get_running_loop()
            build = await loop.run_in_executor(
                self._executor, _build, inputs, self._origin_of(inputs),
                self.build_settings, self._version, self.merge_log.wrap(_direct))
            self._record_version(VersionRecord(self._version, rec.cut_us, rec.kind,
                                               _counts(inputs), False, None, ""), build)
            self._publish(build)

    async def replayed_versions(self, timeout_s: float = 600.0) -> list[str]:
        """After the input ends (and drain()): wait until every recorded version is rebuilt;
        the problems (counts never reached, a replay that went past one) or []."""
        plan = self._plan
        if plan is None:
            return []
        self._plan_problems.extend(plan.finish(self.records))
        self._plan_ready.set()
        async with asyncio.timeout(timeout_s):
            while (len(self.versions) < len(plan.records)  # noqa: ASYNC110
                   and not self._plan_problems):
                await asyncio.sleep(0.01)  # the plan loop publishes; no event says "all"
            async with self._build_lock:
                pass
        return list(self._plan_problems)

    async def final_build(self) -> WorldBuild:
        """Stop listening to the drones and build the world model of everything received.

        This is what a replay must reproduce: the number of frames each link had received
        at this cut goes to the log (TOPIC_REPLAY_CUT), so a replay feeds exactly those,
        and the world model to TOPIC_WORLD_FINAL, logged at receipt time (the world's
        vehicle time is its publish_time and in the message). The adapters
        are closed: call it once, at the end of a run.
        """
        for adapter in self.adapters.values():  # one instant for every drone: no await here
            adapter.detach()
        cut = {link.url.url: link.rx_chunks for link in self.links.values()}
        for adapter in self.adapters.values():
            await adapter.aclose()  # closes the event queues once what they hold is delivered
        for task in self._ingest_tasks.values():
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for record in self.records.values():
            record.local_map.flush()  # the open keyframe's tag observations join the map
        build = await self._batch_version("final")  # the pure function of the whole set
        doc = _world_json(build.world)
        self.final_world_json = exact_dumps(doc)  # the bytes TOPIC_WORLD_FINAL carries
        if self.recorder is not None:  # on the log's clock; the world's own time as publish_time
            t, vt = self._now_us(), build.world.time_us
            self.recorder.write_json(TOPIC_REPLAY_CUT, t, {"rx_frames": cut}, "droneswarm.Json",
                                     publish_time_us=vt)
            self.recorder.write_json(TOPIC_WORLD_FINAL, t, doc, "droneswarm.WorldModel",
                                     publish_time_us=vt)
        return build

    def _publish(self, build: WorldBuild) -> None:
        self._latest = build
        t = self._now_us()
        rec = self.recorder
        if rec is not None:
            rec.write_world(build.world, t)
            for sysid, T in sorted(build.world_from_local.items()):
                rec.write_frame_transform(sysid, t, np.asarray(T))
        for sysid, d in sorted(build.world.drones.items()):
            if d.faulty and sysid not in self._faulty_logged:
                self._faulty_logged.add(sysid)
                self._log_event(t, "warning", f"drone {sysid} quarantined: {d.fault_evidence}")
        task = asyncio.get_running_loop().create_task(self._notify())
        self._notifying.add(task)  # owned until done
        task.add_done_callback(self._notifying.discard)

    async def _notify(self) -> None:
        async with self._world_changed:
            self._world_changed.notify_all()

    def _until_next_line_s(self) -> float:
        """Seconds until just past the next grid line of receipt time (streaming), so a
        version is cut as soon as its line passes instead of up to one interval later;
        at most one interval (a clock that does not move, as a feed link's between
        frames, then still wakes the loop every interval)."""
        interval = self.config.world_interval_s
        if self._stream is None:
            return interval
        iv = self._grid.interval_us
        now = self._now_us()
        return min(interval, ((now // iv + 1) * iv - now) / 1e6 + _LINE_MARGIN_S)

    async def _world_loop(self) -> None:
        while True:
            await asyncio.sleep(self._until_next_line_s())
            if not (self._dirty and self.records):
                continue
            try:
                if self._stream is None:
                    await self._batch_version()
                    continue
                k = self._grid.index_of(self._now_us()) - 1  # the latest line passed
                if k <= self._last_cut:
                    continue
                self._last_cut = k
                inputs = await self._cut_inputs(k)
                await self._stream_version(inputs, k * self._grid.interval_us, "cut")
            except Exception as exc:  # one failed build must not end the builds
                log.exception("world build failed")
                self._log_event(self._now_us(), "error", f"world build failed: {exc!r}")

    @property
    def merge_process_restarts(self) -> int:
        """How often the streaming merge's process died and was replaced (each time the
        merge it was solving was lost); 0 without a stream."""
        return 0 if self._stream is None else self._stream.stats.merge_process_restarts

    @property
    def merge_timeouts(self) -> int:
        """Solves of the streaming merge stopped past their timeout (each a failed merge)."""
        return 0 if self._stream is None else self._stream.stats.merge_timeouts

    @property
    def merges_failed(self) -> int:
        """Failed merges a version did not adopt, keeping the last one that solved."""
        return 0 if self._stream is None else self._stream.stats.merges_failed

    @property
    def latest(self) -> WorldBuild | None:
        return self._latest

    async def world(self) -> AsyncIterator[WorldModel]:
        """Yield each new world model as it is published (the latest one first, if any)."""
        seen = 0
        while True:
            b = self._latest
            if b is not None and b.world.version > seen:
                seen = b.world.version
                yield b.world
                continue
            async with self._world_changed:
                await self._world_changed.wait()

    # ---- helpers for jobs -------------------------------------------------------------------
    def drone_ids(self) -> list[int]:
        return sorted(self.adapters)

    async def for_each(
        self, sysids: Sequence[int], fn: Callable[[DroneAdapter], Any]
    ) -> dict[int, Any]:
        """Run fn(adapter) for every drone at once; results or exceptions by sysid."""
        results = await asyncio.gather(*(fn(self.adapters[s]) for s in sysids),
                                       return_exceptions=True)
        return dict(zip(sysids, results, strict=True))



def _counts(inputs: dict[int, DroneInputs]) -> tuple[tuple[int, int], ...]:
    return tuple((s, inputs[s].n_events) for s in sorted(inputs))


def world_digest(world: WorldModel) -> str:
    """sha256 of the world model's exact JSON (what a replay compares, version by version)."""
    doc = _world_json(world)
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _world_json(world: WorldModel) -> dict[str, Any]:
    from droneswarm.logs.worldcodec import world_to_json

    return world_to_json(world)
