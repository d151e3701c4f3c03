"""End to end at speed-up 1: telemetry-to-world-model latency and supervisor CPU per drone.

For each fleet size N (default 4, 16, 64) and each mode, the bundled sitl fleet
`grid_fleet(N)` (the default field and fault mix: GPS, liar and GPS-denied drones, 10 %
packet loss) runs in real time in its OWN process (`python -m sitl --drones N --speedup 1
--base-port 0`), and a SwarmSupervisor (no recorder) connects to every drone over UDP
loopback. Modes: `stream` (the defaults: streaming versions cut every
`supervisor.world_interval_s` = 0.2 s, a background batch merge every 2 s) and `batch`
(`supervisor.streaming=false`, `world_interval_s=1`: every version a full batch build,
the world path of e562b3c, measured in the same run as the baseline). The drones arm,
take off to 20 m and are sent (DO_REPOSITION) to random points
over the field every few seconds, so poses and tag observations flow. After a warm-up
the run is measured for a fixed wall duration.

Latencies (wall clock, time.time_ns, all in this process):
  ingest  from the wall time a LOCAL_POSITION_NED datagram is handed to the link by the
          event loop (PoseEvent.rx_time_us) to the wall time its PoseEvent has been folded
          into the drone's DroneRecord (the supervisor's ingest task).
  world   from the same rx_time_us to the wall time the first WorldModel that includes
          that pose is published (its drone entry's time_us >= the frame's vehicle
          time_us). World builds are periodic, so this is about interval/2 + build time.
          After the window one more build is awaited (--final-build-s); poses that no
          world model holds by then count with (then - rx_time_us), a lower bound.
  backlog rx_time_us is taken when the event loop reads the socket, so time a datagram
          waits in the kernel buffer is not in the two figures above. The backlog column
          catches it: per drone, (rx wall time - vehicle boot time of the frame) minus its
          minimum over the run, i.e. extra one-way delay against the fastest frame; its
          growth from the first to the last third of the run is shown. (It also grows if
          the sitl fleet itself falls behind real time: see its CPU column.)
CPU: time.process_time of this process (event loop: transport, adapters, ingest, the
world-build and merge threads) plus the merge process's, over the measured window (the
merge process's share is printed at the end of each run's row), as % of one core and as CPU
ms per drone per wall second; the sitl
fleet's process is shown separately and is not part of the supervisor's figure. Also
shown: event-loop lag (a 0.5 s sleep's oversleep), the wall and CPU time of the input
snapshot (`sup.inputs()`) each build takes on the event loop, build wall times, and the
load average (the machine may be shared: wall-clock figures then include waiting for a
core, CPU figures do not).

Build cost per version: the CPU time (thread time) of each version's build in the world
thread, median over the versions of the first and of the second half of the window
("min 1" / "min 2" with --duration-s 120); merges: the background batch merges' count and
median CPU s (streaming). Memory per drone: this process's RSS growth from before the
supervisor started to the end of the window, / N.

"Keeps up": over the measured window the ingest queues do not grow (median depth in the
last third <= first third + N), neither the ingest latency nor the backlog trends up
(last-third median <= first-third median + 20 ms), the world latency does not trend up
(last third <= 1.5 x first third + 250 ms), no event was dropped, and the supervisor
(ingest + builds) uses at most one core. The largest N that keeps up is printed, with a
linear estimate of N at one core from the CPU per drone of the largest N measured.

    .venv/bin/python bench/e2e.py                    # 4, 16, 64 drones, 40 s each
    .venv/bin/python bench/e2e.py --quick            # 4 and 16 drones, 10 s each
    .venv/bin/python bench/e2e.py --sizes 8 --duration-s 20
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import cProfile
import math
import os
import pstats
import signal
import statistics
import sys
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import droneswarm.swarm.supervisor as supervisor_mod
import droneswarm.world.stream as stream_mod
from droneswarm.errors import ConfigError
from droneswarm.geo import GeoOrigin
from droneswarm.logs import FlightRecorder
from droneswarm.mavlink.adapter import DroneAdapter
from droneswarm.mavlink.events import Event, Observation, PoseEvent
from droneswarm.mavlink.link import wall_time_us
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.supervisor import SwarmSupervisor
from droneswarm.world import WorldModel
from droneswarm.world.build import WorldBuild
from droneswarm.world.records import DroneRecord
from droneswarm.world.versions import VersionRecord
from sitl.generate import grid_fleet

ROOT = Path(__file__).resolve().parent.parent
CLK_TCK = os.sysconf("SC_CLK_TCK")
MAV_CMD_DO_REPOSITION = 192
ALT_M = 20.0  # flight altitude above the origin
FIELD_M = 100.0  # the default survey field: 0..100 m north and east
GOTO_PERIOD_S = 6.0  # each drone gets a new point this often
SAMPLE_PERIOD_S = 0.5  # queue depth / loop lag sampling
SLOW_VERSION_S = 0.2  # --profile-dir: versions of at least this much CPU profiled apart


# ---- CPU time of other processes --------------------------------------------------------
def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process pid (Linux /proc), 0 if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0.0
    fields = text.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def worker_pids(sup: SwarmSupervisor) -> list[int]:
    """PIDs of the supervisor's worker processes (the streaming merge's solver)."""
    stream = getattr(sup, "_stream", None)  # the streaming merge's solver process
    pid = stream.merge_process_pid if stream is not None else None
    return [] if pid is None else [pid]


# ---- the fleet in its own process -------------------------------------------------------
FLEET_CPUS: list[int] = []  # --supervisor-core: the CPUs the fleet process may use


class FleetProcess:
    """`python -m sitl --drones N --speedup 1 --base-port 0` as a child process."""

    def __init__(self, n: int, seed: int) -> None:
        self.n = n
        self.seed = seed
        self.proc: asyncio.subprocess.Process | None = None
        self.urls: list[str] = []

    async def __aenter__(self) -> FleetProcess:
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sitl", "--drones", str(self.n), "--speedup", "1",
            "--base-port", "0", "--seed", str(self.seed),
            cwd=ROOT, stdout=asyncio.subprocess.PIPE,
        )  # fmt: skip
        assert self.proc.stdout is not None
        if FLEET_CPUS:  # --supervisor-core: the fleet stays off the supervisor's CPU
            os.sched_setaffinity(self.proc.pid, set(FLEET_CPUS))
        try:
            async with asyncio.timeout(60.0):
                while True:
                    line = (await self.proc.stdout.readline()).decode()
                    if not line:
                        raise RuntimeError(f"sitl exited early (code {self.proc.returncode})")
                    if "connect:" in line:
                        self.urls.append(line.rsplit("connect:", 1)[1].strip())
                    if line.startswith("Ctrl-C"):
                        break
        except BaseException:
            await self.aclose()
            raise
        if len(self.urls) != self.n:
            await self.aclose()
            raise RuntimeError(f"sitl printed {len(self.urls)} URLs for {self.n} drones")
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        p = self.proc
        if p is None or p.returncode is not None:
            return
        p.send_signal(signal.SIGTERM)
        try:
            out, _ = await asyncio.wait_for(p.communicate(), 10.0)
            for line in out.decode(errors="replace").splitlines():
                if line.startswith("sitl: stopped"):  # did the fleet keep real time?
                    print(f"  {line}", flush=True)
        except TimeoutError:
            p.kill()
            await p.wait()

    def cpu_s(self) -> float:
        return proc_cpu_s(self.proc.pid) if self.proc is not None else 0.0


# ---- probes on the supervisor -----------------------------------------------------------
@dataclass
class Probe:
    """Latency and queue samples of one run; times in wall microseconds / seconds."""

    n: int
    window_start_us: int = 0
    window_end_us: int = 2**62
    half_s: float = math.inf  # the window's first half ends here (s after its start)
    profile_parts: tuple[list[cProfile.Profile], ...] = field(
        default_factory=lambda: ([], [], []))  # first half, second half, slow versions
    pending: dict[int, deque[tuple[int, int]]] = field(default_factory=dict)
    ingest: list[tuple[float, float]] = field(default_factory=list)  # (t_s, latency_ms)
    world: list[tuple[float, float]] = field(default_factory=list)
    offsets: list[tuple[float, int, int]] = field(default_factory=list)  # (t_s, sysid, us)
    queue: list[tuple[float, int]] = field(default_factory=list)
    loop_lag_ms: list[float] = field(default_factory=list)
    build_s: list[float] = field(default_factory=list)
    inputs_ms: list[float] = field(default_factory=list)  # snapshot taken in the event loop
    inputs_cpu_ms: list[float] = field(default_factory=list)  # the same, thread CPU time
    worlds: int = 0
    version_cpu: list[tuple[float, float]] = field(default_factory=list)  # (t_s, cpu ms)
    merge_cpu_s: list[float] = field(default_factory=list)
    adopt_cpu_ms: list[float] = field(default_factory=list)  # versions that adopted a merge
    advance_cpu_ms: list[float] = field(default_factory=list)  # merges advanced (merge thread)
    observations: int = 0  # tag / target observations folded in the window
    unpublished: int = 0  # window poses no world model had included at the end

    def _in_window(self, rx_us: int) -> bool:
        return 0 < self.window_start_us <= rx_us < self.window_end_us

    def on_pose(self, sysid: int, ev: PoseEvent, now_us: int) -> None:
        self.pending.setdefault(sysid, deque()).append((ev.time_us, ev.rx_time_us))
        if self._in_window(ev.rx_time_us):
            t_s = (ev.rx_time_us - self.window_start_us) / 1e6
            self.ingest.append((t_s, (now_us - ev.rx_time_us) / 1e3))
            self.offsets.append((t_s, sysid, ev.rx_time_us - ev.time_us))

    def on_world(self, world: WorldModel, now_us: int) -> None:
        self.worlds += 1
        for sysid, d in world.drones.items():
            q = self.pending.get(sysid)
            while q and q[0][0] <= d.time_us:
                _, rx_us = q.popleft()
                if self._in_window(rx_us):
                    t_s = (rx_us - self.window_start_us) / 1e6
                    self.world.append((t_s, (now_us - rx_us) / 1e3))

    def censor(self, now_us: int) -> None:
        """Poses of the window no world model included by now count with now - rx (a
        lower bound of their latency), so slow builds cannot hide from the percentiles."""
        for q in self.pending.values():
            for _, rx_us in q:
                if self._in_window(rx_us):
                    t_s = (rx_us - self.window_start_us) / 1e6
                    self.world.append((t_s, (now_us - rx_us) / 1e3))
                    self.unpublished += 1
            q.clear()

    def backlog_ms(self) -> list[tuple[float, float]]:
        """(t_s, extra one-way delay ms) against each drone's fastest frame."""
        best: dict[int, int] = {}
        for _, s, off in self.offsets:
            best[s] = min(best.get(s, off), off)
        return [(t, (off - best[s]) / 1e3) for t, s, off in self.offsets]


def rss_mb() -> float:
    """Resident set size of this process, MB (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return math.nan


def patch_build_timers(probe_of: list[Probe], profile_dir: Path | None = None) -> None:
    """Time every version's build and every background merge in the thread that runs it
    (module functions, looked up at call time by the supervisor and the stream); with
    profile_dir, also cProfile the versions of each half of the window (written there as
    `steps-N-half{1,2}.prof` at the end of the run of N drones; versions of at least
    SLOW_VERSION_S of CPU go to `steps-N-slow.prof` instead)."""
    step, batch, epoch = supervisor_mod._stream_step, supervisor_mod._build, stream_mod._run_epoch
    advance = getattr(stream_mod, "_advance", None)  # None: a checkout without advances

    def timed(fn: Any, merge: bool, kind: str = "") -> Any:
        def run(*a: Any) -> Any:
            p = probe_of[0] if probe_of else None
            prof = None
            if profile_dir is not None and not merge and p is not None and p.window_start_us:
                prof = cProfile.Profile()  # one per version: slow ones are kept apart
                prof.enable()
            c0 = time.thread_time()
            try:
                return fn(*a)
            finally:
                if prof is not None:
                    prof.disable()
                if p is not None and p.window_start_us:
                    cpu = time.thread_time() - c0
                    t_s = (wall_time_us() - p.window_start_us) / 1e6
                    if prof is not None:
                        part = 2 if cpu >= SLOW_VERSION_S else 0 if t_s < p.half_s else 1
                        p.profile_parts[part].append(prof)
                    if kind == "advance":
                        p.advance_cpu_ms.append(1e3 * cpu)
                    elif merge:
                        p.merge_cpu_s.append(cpu)
                    elif wall_time_us() < p.window_end_us:
                        p.version_cpu.append((t_s, 1e3 * cpu))
                        if kind == "step" and a[4]:  # (stream, inputs, origin, version, adopt..
                            p.adopt_cpu_ms.append(1e3 * cpu)
        return run

    setattr(supervisor_mod, "_stream_step", timed(step, False, "step"))  # noqa: B010 (bench)
    if advance is not None:
        setattr(stream_mod, "_advance", timed(advance, True, "advance"))  # noqa: B010
    setattr(supervisor_mod, "_build", timed(batch, False))  # noqa: B010
    setattr(stream_mod, "_run_epoch", timed(epoch, True))  # noqa: B010


PROBE: list[Probe] = []  # the probe of the run in progress (for the build timers)


def attach_probe(sup: SwarmSupervisor, probe: Probe) -> None:
    """Wrap the supervisor's fold, publish and build steps (instance attributes only)."""
    fold = sup._on_event
    publish = sup._publish
    build_now = sup.build_now
    inputs = sup.inputs

    def on_event(sysid: int, record: DroneRecord, ev: Event) -> None:
        fold(sysid, record, ev)
        if type(ev) is PoseEvent:
            probe.on_pose(sysid, ev, wall_time_us())
        elif type(ev) is Observation and probe._in_window(wall_time_us()):
            probe.observations += 1

    def on_publish(build: WorldBuild) -> None:
        publish(build)
        probe.on_world(build.world, wall_time_us())

    async def timed_build() -> WorldBuild:
        t0 = time.perf_counter()
        try:
            return await build_now()
        finally:
            if probe.window_start_us:
                probe.build_s.append(time.perf_counter() - t0)

    def timed_inputs() -> Any:
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            return inputs()
        finally:
            if probe.window_start_us:
                probe.inputs_ms.append(1e3 * (time.perf_counter() - t0))
                probe.inputs_cpu_ms.append(1e3 * (time.thread_time() - c0))

    setattr(sup, "inputs", timed_inputs)  # noqa: B010
    setattr(sup, "_on_event", on_event)  # noqa: B010  (instance override, bench only)
    setattr(sup, "_publish", on_publish)  # noqa: B010
    setattr(sup, "build_now", timed_build)  # noqa: B010


async def sample(sup: SwarmSupervisor, probe: Probe) -> None:
    """Ingest queue depth (events waiting in every drone's queue) and event-loop lag."""
    while True:
        t0 = time.perf_counter()
        await asyncio.sleep(SAMPLE_PERIOD_S)
        lag_s = time.perf_counter() - t0 - SAMPLE_PERIOD_S
        if probe.window_start_us:
            t_s = (wall_time_us() - probe.window_start_us) / 1e6
            probe.queue.append((t_s, sum(len(s) for s in sup._subs.values())))
            probe.loop_lag_ms.append(1e3 * lag_s)


async def next_version(sup: SwarmSupervisor) -> None:
    """Wait for the first world version published after this call (its cut is later)."""
    seen = sup.latest.world.version if sup.latest is not None else 0
    async for world in sup.world():
        if world.version > seen + 1:  # the one in progress may hold an earlier cut
            return


# ---- flying -----------------------------------------------------------------------------
async def take_off(sup: SwarmSupervisor) -> int:
    """Arm and take off every drone; returns how many failed."""

    async def up(a: DroneAdapter) -> None:
        await a.arm()
        await a.takeoff(ALT_M)

    res = await sup.for_each(sup.drone_ids(), up)
    return sum(1 for r in res.values() if isinstance(r, BaseException))


async def wander(sup: SwarmSupervisor, origin: GeoOrigin, seed: int, fails: list[int]) -> None:
    """Send drones to random points over the field, spread evenly over GOTO_PERIOD_S."""
    rng = np.random.default_rng(seed)
    sysids = sup.drone_ids()
    step_s = GOTO_PERIOD_S / len(sysids)
    pending: set[asyncio.Task[Any]] = set()

    async def goto(a: DroneAdapter) -> None:
        north, east = rng.uniform(0.0, FIELD_M, 2)
        lat, lon, _ = origin.to_geodetic(np.array([north, east, -ALT_M]))
        try:
            await a.command(MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat, lon,
                            origin.alt_m + ALT_M, timeout_s=1.0, retries=2)
        except Exception:
            fails[0] += 1

    try:
        i = 0
        while True:
            t = asyncio.create_task(goto(sup.adapters[sysids[i % len(sysids)]]))
            pending.add(t)
            t.add_done_callback(pending.discard)
            i += 1
            await asyncio.sleep(step_s)
    finally:
        for t in list(pending):
            t.cancel()
        for t in list(pending):
            with contextlib.suppress(asyncio.CancelledError):
                await t


# ---- one fleet size ---------------------------------------------------------------------
@dataclass(frozen=True)
class Row:
    n: int
    wall_s: float
    ingest_ms: tuple[float, float]  # median, p99
    world_ms: tuple[float, float]
    backlog_growth_ms: float
    ingest_growth_ms: float
    world_first_last_ms: tuple[float, float]
    queue_first_last: tuple[float, float]
    queue_max: int
    sup_cpu_pct: float  # ingest + builds, % of one core
    ingest_cpu_pct: float  # this process only
    merge_proc_cpu_pct: float  # the merge process (GTSAM solves), % of one core
    fleet_cpu_pct: float
    cpu_ms_per_drone_s: float
    builds: int
    build_median_s: float
    loop_lag_p99_ms: float
    dropped: int
    cmd_fails: int
    poses: int
    unpublished: int
    observations: int
    inputs_ms: tuple[float, float]  # median, max of the event-loop snapshot per build
    inputs_cpu_ms: float  # median CPU time of that snapshot
    load: float  # 1-minute load average at the end of the window
    mode: str
    version_cpu_ms: tuple[float, float]  # median CPU per version, first / second half
    merges: int
    merge_median_s: float
    merge_spans_s: list[float]  # adopted in the window: start cut -> adopting cut, s
    adopt_cpu_ms: list[float]  # CPU of each version in the window that adopted a merge
    slow_versions: int  # versions in the window of at least SLOW_VERSION_S of CPU
    version_cpu_max_ms: float
    world_max_ms: float  # the largest world latency of the window
    advance_cpu_ms: list[float]  # CPU of each merge's advance (merge thread) from the window
    mb_per_drone: float
    ingest_why: str  # "-" when ingest keeps up, else the failed criteria
    world_why: str
    setup_s: float
    teardown_s: float
    # the merge process's troubles: restarts, solves stopped past their timeout, failed
    # merges not adopted; and the longest solve it answered (s)
    merge_troubles: tuple[int, int, int] = (0, 0, 0)
    longest_solve_s: float = math.nan

    @property
    def ingest_keeps_up(self) -> bool:
        return self.ingest_why == "-"

    @property
    def world_keeps_up(self) -> bool:
        return self.world_why == "-"


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def _thirds(samples: list[tuple[float, float]], dur_s: float) -> tuple[float, float]:
    """Median of the values in the first and in the last third of the window."""
    first = [v for t, v in samples if t < dur_s / 3]
    last = [v for t, v in samples if t >= 2 * dur_s / 3]
    med = statistics.median
    return (med(first) if first else math.nan, med(last) if last else math.nan)


MODES = {"stream": [], "batch": ["supervisor.streaming=false", "supervisor.world_interval_s=1"]}


def _recorder(args: argparse.Namespace, n: int, mode: str,
              settings: SwarmSettings) -> contextlib.AbstractContextManager[Any]:
    """With --record: a FlightRecorder, what `fly` records (raw frames, stage channels,
    versions, merges, /swarm/inputs); its writer thread's CPU is the supervisor's."""
    if args.record is None:
        return contextlib.nullcontext()
    return FlightRecorder(args.record / f"e2e-{n}-{mode}-{int(time.time())}.mcap",
                          config=settings.as_dict(), name="e2e")


async def run_size(n: int, args: argparse.Namespace, mode: str = "stream") -> Row:
    scenario = grid_fleet(n)
    origin = scenario.origin.geo()
    settings = SwarmSettings().override([*MODES[mode], *args.config])
    probe = Probe(n)
    probe.half_s = args.duration_s / 2
    PROBE[:] = [probe]
    rss0 = rss_mb()
    fails = [0]
    t_setup = time.perf_counter()
    with _recorder(args, n, mode, settings) as recorder:
        async with FleetProcess(n, args.seed) as fleet:
            sup = SwarmSupervisor.from_settings(fleet.urls, settings, origin=origin,
                                                expected_sysids=list(range(1, n + 1)),
                                                recorder=recorder,
                                                record_inputs=not args.record_no_inputs)
            attach_probe(sup, probe)
            async with sup:
                await sup.wait_for_drones(n, timeout_s=60.0)
                failed = await take_off(sup)
                if failed:
                    print(f"  {failed} of {n} drones did not take off", file=sys.stderr)
                tasks = [asyncio.create_task(wander(sup, origin, args.seed, fails)),
                         asyncio.create_task(sample(sup, probe))]
                try:
                    await asyncio.sleep(args.warmup_s)  # climbing, first builds, worker started
                    setup_s = time.perf_counter() - t_setup
                    pids = worker_pids(sup)
                    cpu0 = time.process_time()
                    wcpu0 = sum(proc_cpu_s(p) for p in pids)
                    fcpu0 = fleet.cpu_s()
                    wall0 = time.perf_counter()
                    fails[0] = 0
                    probe.window_start_us = wall_time_us()
                    await asyncio.sleep(args.duration_s)
                    probe.window_end_us = wall_time_us()
                    spans = merge_spans_s(sup.versions, probe.window_start_us,
                                          probe.window_end_us)
                    adopted_s = [(v.cut_us - probe.window_start_us) / 1e6 for v in sup.versions
                                 if v.adopt is not None
                                 and probe.window_start_us <= v.cut_us < probe.window_end_us]
                    wall = time.perf_counter() - wall0
                    cpu = time.process_time() - cpu0
                    wcpu = sum(proc_cpu_s(p) for p in pids) - wcpu0
                    mb = (rss_mb() - rss0) / n
                    fcpu = fleet.cpu_s() - fcpu0
                    t_down = time.perf_counter()
                    with contextlib.suppress(TimeoutError):  # publishes the window's last poses
                        if mode == "stream":  # the next periodic version (build_now merges)
                            await asyncio.wait_for(next_version(sup), args.final_build_s)
                        else:
                            await asyncio.wait_for(sup.build_now(), args.final_build_s)
                    probe.censor(wall_time_us())
                    for pid in worker_pids(sup):  # a build still running: do not wait for it
                        with contextlib.suppress(OSError):
                            os.kill(pid, signal.SIGTERM)
                finally:
                    for t in tasks:
                        t.cancel()
                    for t in tasks:
                        with contextlib.suppress(asyncio.CancelledError):
                            await t
                dropped = sum(a.state.events_dropped for a in sup.adapters.values())
                troubles = (sup.merge_process_restarts, sup.merge_timeouts, sup.merges_failed)
                stream = sup._stream
                longest = stream.stats.longest_solve_s if stream is not None else math.nan
    teardown_s = time.perf_counter() - t_down
    PROBE.clear()
    if args.timeline:
        print_timeline(probe, adopted_s)
    if args.profile_dir is not None:
        for name, part in zip(("half1", "half2", "slow"), probe.profile_parts, strict=True):
            if part:
                stats = pstats.Stats(part[0])
                for prof in part[1:]:
                    stats.add(prof)
                stats.dump_stats(str(args.profile_dir / f"steps-{n}-{name}.prof"))
            print(f"  profile {name}: {len(part)} versions", flush=True)
    row = summarize(probe, n, wall, cpu, wcpu, fcpu, dropped, fails[0], args.duration_s,
                    setup_s, teardown_s, mode, mb, spans)
    return replace(row, merge_troubles=troubles, longest_solve_s=longest)


def summarize(probe: Probe, n: int, wall: float, cpu: float, wcpu: float, fcpu: float,
              dropped: int, cmd_fails: int, dur_s: float, setup_s: float,
              teardown_s: float, mode: str = "stream", mb: float = math.nan,
              spans: list[float] | None = None) -> Row:
    half = dur_s / 2
    v1 = [c for t, c in probe.version_cpu if t < half]
    v2 = [c for t, c in probe.version_cpu if t >= half]
    ing = [v for _, v in probe.ingest]
    wld = [v for _, v in probe.world]
    b0, b1 = _thirds(probe.backlog_ms(), dur_s)
    i0, i1 = _thirds(probe.ingest, dur_s)
    w0, w1 = _thirds(probe.world, dur_s)
    q0, q1 = _thirds([(t, float(d)) for t, d in probe.queue], dur_s)
    sup_pct = 100.0 * (cpu + wcpu) / wall
    why = []
    if not q1 <= q0 + n:
        why.append("queue")
    if not i1 <= i0 + 20.0:
        why.append("latency")
    if not b1 <= b0 + 20.0:
        why.append("backlog")
    if dropped:
        why.append("dropped")
    if 100.0 * cpu / wall > 100.0:
        why.append("cpu")
    wwhy = []
    if not w1 <= 1.5 * w0 + 250.0:
        wwhy.append("latency")
    if sup_pct > 100.0:
        wwhy.append("cpu")
    return Row(
        n=n, wall_s=wall,
        ingest_ms=(_pct(ing, 50), _pct(ing, 99)), world_ms=(_pct(wld, 50), _pct(wld, 99)),
        backlog_growth_ms=b1 - b0, ingest_growth_ms=i1 - i0, world_first_last_ms=(w0, w1),
        queue_first_last=(q0, q1), queue_max=max((d for _, d in probe.queue), default=0),
        sup_cpu_pct=sup_pct, ingest_cpu_pct=100.0 * cpu / wall,
        merge_proc_cpu_pct=100.0 * wcpu / wall, fleet_cpu_pct=100.0 * fcpu / wall,
        cpu_ms_per_drone_s=1e3 * (cpu + wcpu) / wall / n,
        builds=len(probe.build_s),
        build_median_s=statistics.median(probe.build_s) if probe.build_s else math.nan,
        loop_lag_p99_ms=_pct(probe.loop_lag_ms, 99), dropped=dropped, cmd_fails=cmd_fails,
        poses=len(ing), unpublished=probe.unpublished, observations=probe.observations,
        mode=mode, version_cpu_ms=(_pct(v1, 50), _pct(v2, 50)), merges=len(probe.merge_cpu_s),
        merge_median_s=_pct(probe.merge_cpu_s, 50), merge_spans_s=spans or [], mb_per_drone=mb,
        adopt_cpu_ms=list(probe.adopt_cpu_ms), advance_cpu_ms=list(probe.advance_cpu_ms),
        slow_versions=sum(1 for _, c in probe.version_cpu if c >= 1e3 * SLOW_VERSION_S),
        version_cpu_max_ms=max((c for _, c in probe.version_cpu), default=math.nan),
        world_max_ms=max(wld, default=math.nan),
        ingest_why=",".join(why) or "-",
        world_why=",".join(wwhy) or "-", setup_s=setup_s, teardown_s=teardown_s,
        inputs_ms=(_pct(probe.inputs_ms, 50), max(probe.inputs_ms, default=math.nan)),
        inputs_cpu_ms=_pct(probe.inputs_cpu_ms, 50), load=os.getloadavg()[0],
    )  # fmt: skip


def print_timeline(probe: Probe, adopted_s: list[float], bin_s: float = 5.0) -> None:
    """Each bin_s of the window whose world latency reached 1 s: where the p99 comes from."""
    bins: dict[int, list[float]] = {}
    for t, lat in probe.world:
        bins.setdefault(int(t // bin_s), []).append(lat)
    print("  timeline (bins with world latency >= 1 s): t s | max / p50 ms | version CPU "
          "max ms | loop lag max ms | adoptions (cut s)")
    for b in sorted(bins):
        lats = bins[b]
        if max(lats) < 1000.0:
            continue
        lo, hi = b * bin_s, (b + 1) * bin_s
        vc = [c for t, c in probe.version_cpu if lo <= t < hi]
        lag = [x for (t, _), x in zip(probe.queue, probe.loop_lag_ms, strict=False)
               if lo <= t < hi]
        ad = [f"{a:.1f}" for a in adopted_s if lo - bin_s <= a < hi]
        print(f"    {lo:6.0f} | {max(lats):6.0f} / {_pct(lats, 50):5.0f} | "
              f"{max(vc, default=math.nan):7.0f} | {max(lag, default=math.nan):6.0f} | "
              f"{', '.join(ad) or '-'}", flush=True)


def merge_spans_s(versions: list[VersionRecord], t0_us: int, t1_us: int) -> list[float]:
    """The background merges adopted in [t0_us, t1_us): each one's start cut to the cut of
    the version that adopted it, in s (what supervisor.merge_duty stretches)."""
    started = {v.version: v.cut_us for v in versions if v.start_merge}
    return [(v.cut_us - started[v.adopt]) / 1e6 for v in versions
            if v.adopt is not None and v.adopt in started and t0_us <= v.cut_us < t1_us]


def _verdict(why: str) -> str:
    return "yes" if why == "-" else f"NO ({why})"


def print_row(r: Row) -> None:
    """The row of the main table, printed as soon as its run ends."""
    v1, v2 = r.version_cpu_ms
    print(f"  row: | {r.n} | {r.mode} | {r.world_ms[0]:.0f} | {r.world_ms[1]:.0f} | "
          f"{r.sup_cpu_pct:.1f} | {r.cpu_ms_per_drone_s:.2f} | {v1:.1f} / {v2:.1f} | "
          f"{r.merges} ({r.merge_median_s:.2f}) | {r.mb_per_drone:.2f} | {r.load:.1f} | "
          f"merge process {r.merge_proc_cpu_pct:.1f} % | merge spans s "
          f"{', '.join(f'{x:.1f}' for x in r.merge_spans_s) or '-'} | adopting versions ms "
          f"{', '.join(f'{x:.0f}' for x in r.adopt_cpu_ms) or '-'} | advances ms "
          f"{', '.join(f'{x:.0f}' for x in r.advance_cpu_ms) or '-'} | versions >= "
          f"{1e3 * SLOW_VERSION_S:.0f} ms CPU {r.slow_versions}, largest "
          f"{r.version_cpu_max_ms:.0f} ms | world latency max {r.world_max_ms:.0f} ms | "
          f"merge restarts / timeouts / failed {'/'.join(map(str, r.merge_troubles))}, "
          f"longest solve {r.longest_solve_s:.1f} s |", flush=True)


def print_table(rows: list[Row]) -> None:
    print("| drones | mode | median ms | p99 ms | sup CPU % | CPU ms/drone/s | "
          "build ms/version 1st/2nd half | ratio | merges (median CPU s) | MB/drone | "
          "keeps up: ingest | world |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        v1, v2 = r.version_cpu_ms
        print(f"| {r.n} | {r.mode} | {r.world_ms[0]:.0f} | {r.world_ms[1]:.0f} | "
              f"{r.sup_cpu_pct:.1f} | {r.cpu_ms_per_drone_s:.2f} | {v1:.1f} / {v2:.1f} | "
              f"{v2 / v1 if v1 > 0 else math.nan:.2f} | "
              f"{r.merges} ({r.merge_median_s:.2f}) | {r.mb_per_drone:.2f} | "
              f"{_verdict(r.ingest_why)} | {_verdict(r.world_why)} |")
    print("latency: LOCAL_POSITION_NED receipt -> first published WorldModel holding it;")
    print("sup CPU: event loop + world and merge threads; build: CPU per version in the "
          "world thread; keeps up: see the module docstring")
    print()
    print(f"{'drones':>6} {'ingest med/p99 ms':>18} {'backlog +ms':>11} {'world 1st/3rd ms':>17} "
          f"{'queue 1st/3rd':>13} {'q max':>6} {'loop %':>6} {'fleet %':>7} "
          f"{'builds':>6} {'build s':>7} {'snapshot ms':>12} {'cpu':>5} {'loop lag p99':>12} "
          f"{'poses':>6} {'unpub':>6} {'obs':>6} {'drop':>5} {'cmd fail':>8} {'load':>5}")
    for r in rows:
        print(f"{r.n:>6} {r.ingest_ms[0]:>8.2f}/{r.ingest_ms[1]:<9.2f} "
              f"{r.backlog_growth_ms:>11.1f} "
              f"{r.world_first_last_ms[0]:>8.0f}/{r.world_first_last_ms[1]:<8.0f} "
              f"{r.queue_first_last[0]:>6.0f}/{r.queue_first_last[1]:<6.0f} {r.queue_max:>6} "
              f"{r.ingest_cpu_pct:>6.1f} {r.fleet_cpu_pct:>7.1f} {r.builds:>6} "
              f"{r.build_median_s:>7.2f} {r.inputs_ms[0]:>5.0f}/{r.inputs_ms[1]:<6.0f} "
              f"{r.inputs_cpu_ms:>5.0f} "
              f"{r.loop_lag_p99_ms:>12.1f} {r.poses:>6} {r.unpublished:>6} "
              f"{r.observations:>6} {r.dropped:>5} {r.cmd_fails:>8} {r.load:>5.1f}")
    print("backlog: growth of the extra one-way delay, first to last third; loop %: this "
          "process's CPU (transport, adapters, ingest); snapshot: sup.inputs() in the loop, "
          "wall median/max and CPU median per build; unpub: window poses no world model "
          "held at the end (counted in the percentiles as at least end - receipt); "
          "load: 1-min load average")


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=None, help="comma-separated fleet sizes (4,16,64)")
    ap.add_argument("--duration-s", type=float, default=None, help="measured wall s per size")
    ap.add_argument("--warmup-s", type=float, default=8.0, help="wall s before measuring")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--final-build-s", type=float, default=30.0,
                    help="wait this long for the build after the window, then give up")
    ap.add_argument("--quick", action="store_true", help="4 and 16 drones, 10 s each")
    ap.add_argument("--modes", default="stream,batch",
                    help="comma-separated: stream (the defaults), batch (the baseline)")
    ap.add_argument("--config", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="a setting for every run (repeatable), e.g. supervisor.merge_duty=1")
    ap.add_argument("--profile-dir", type=Path, default=None,
                    help="cProfile the versions of each half of the window, written here "
                         "(steps-N-half1/2.prof; versions of over 0.2 s CPU in steps-N-slow.prof)")
    ap.add_argument("--supervisor-core", type=int, default=None, metavar="K",
                    help="pin this process (and so its merge process) to CPU K and the "
                         "sitl fleet to the others: the issue's 'supervisor on one core'")
    ap.add_argument("--record", type=Path, default=None, metavar="DIR",
                    help="record each run as `fly` does, in DIR (see _recorder)")
    ap.add_argument("--record-no-inputs", action="store_true",
                    help="with --record: leave /swarm/inputs out (its cost, by difference)")
    ap.add_argument("--timeline", action="store_true",
                    help="print each 5 s of the window whose world latency reached 1 s: "
                         "its max latency, version CPU, loop lag and adoptions")
    args = ap.parse_args()
    if args.sizes is None:
        args.sizes = "4,16" if args.quick else "4,16,64"
    if args.duration_s is None:
        args.duration_s = 10.0 if args.quick else 40.0
    sizes = [int(s) for s in args.sizes.split(",")]
    if any(not 1 <= n <= 250 for n in sizes):
        ap.error(f"--sizes: the bundled fleet has 1..250 vehicles (MAVLink sysids), got {sizes}")
    modes = [m for m in args.modes.split(",") if m]
    for m in modes:
        if m not in MODES:
            ap.error(f"unknown mode {m!r}; known: {sorted(MODES)}")
    try:
        SwarmSettings().override(args.config)
    except ConfigError as e:
        ap.error(f"--config: {e}")
    if args.profile_dir is not None:
        args.profile_dir.mkdir(parents=True, exist_ok=True)
    if args.supervisor_core is not None:
        cpus = os.sched_getaffinity(0)
        if args.supervisor_core not in cpus or len(cpus) < 2:
            ap.error(f"--supervisor-core {args.supervisor_core}: this process may run on "
                     f"CPUs {sorted(cpus)}; it needs that one and another for the fleet")
        FLEET_CPUS[:] = sorted(cpus - {args.supervisor_core})
        os.sched_setaffinity(0, {args.supervisor_core})  # children spawned later inherit
        print(f"supervisor pinned to CPU {args.supervisor_core}, the fleet to {FLEET_CPUS}",
              flush=True)
    patch_build_timers(PROBE, args.profile_dir)
    print(f"e2e at speed-up 1: grid_fleet(N) in its own process, modes {modes}, "
          f"{args.duration_s:g} s measured after "
          f"{args.warmup_s:g} s warm-up; {os.cpu_count()} CPUs", flush=True)
    rows: list[Row] = []
    for n, mode in [(n, m) for n in sizes for m in modes]:
        rows.append(await run_size(n, args, mode))
        r = rows[-1]
        print(f"  {n} drones, {mode}: world latency {r.world_ms[0]:.0f}/{r.world_ms[1]:.0f} ms, "
              f"ingest {r.ingest_ms[0]:.2f}/{r.ingest_ms[1]:.2f} ms, supervisor "
              f"{r.sup_cpu_pct:.1f} % of a core; ingest keeps up: {_verdict(r.ingest_why)}, "
              f"world: {_verdict(r.world_why)} (setup {r.setup_s:.0f} s, teardown "
              f"{r.teardown_s:.0f} s)", flush=True)
        print_row(r)
    print()
    print_table(rows)
    for mode in modes:
        summary_of(mode, [r for r in rows if r.mode == mode])


def summary_of(mode: str, rows: list[Row]) -> None:
    if not rows:
        return
    good = [r.n for r in rows if r.ingest_keeps_up]
    good_world = [r.n for r in rows if r.world_keeps_up and r.ingest_keeps_up]
    big = max(rows, key=lambda r: r.n)
    est_total = int(1000.0 / big.cpu_ms_per_drone_s)
    est_ingest = int(100.0 * big.n / big.ingest_cpu_pct) if big.ingest_cpu_pct > 0 else 0
    print()
    print(f"{mode}: largest fleet measured whose ingest keeps up: {max(good) if good else 'none'}; "
          f"whose world models keep up too: {max(good_world) if good_world else 'none'}")
    print(f"linear CPU estimate at one core from the {big.n}-drone row: {est_total} drones "
          f"(event loop alone, builds on another core: {est_ingest}); CPU is not the only "
          f"limit: see the backlog, loop lag and build columns")


if __name__ == "__main__":
    asyncio.run(main())
