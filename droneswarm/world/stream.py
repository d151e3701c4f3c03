"""WorldStream: world versions whose cost follows what changed, not the flight so far.

A version is built in two parts:

- foreground (`step`, every version): the contributions that are new since the previous
  version (each drone's observations past the count it had, drones in sysid order,
  observations in seq order) are moved into the world frame with the frames of the
  current *epoch* and added to one persistent Ledger and persistent TargetTrackers; the
  world model is read out of them. A tag key's new observations go to the ledger once
  they are `tag_batch_fraction` (10 %) of its rows (`TagBatches`: the ledger re-gates a
  key from all its rows, so feeding every key every version grew with the flight). Its
  cost is the new observations plus one pass over the drones and the keys given rows;
- background (`start_merge`, every few seconds of receipt time): the full robust batch
  build (`batch_state`: GPS frames, the robust pose-graph merge with its consistency
  tests and quarantine exclusion, a ledger and trackers rebuilt from the whole set with
  those frames) runs in its own thread on the version's immutable inputs. It becomes the
  new epoch when a later version adopts it (`adopt`): the foreground takes its frames,
  ledger and trackers and catches up with the observations received since its cut.

Re-framed contributions. A contribution's world-frame value depends on its drone's frame,
which a merge moves. Frames therefore change only at an epoch: between epochs every
contribution is framed with the epoch's frames (a merged drone's keyframes newer than the
merge are placed by odometry from its last merged pose: `DroneFrame.at` holds the last
correction), and at an epoch the ledger holding the old values is not patched but
replaced by the batch job's, which re-framed every contribution with the new frames. A
ledger never holds one observation framed two ways. Drones without a frame at the epoch
(no GPS yet, not merged yet) contribute nothing until an epoch frames them; their
observations are then all fused at once.

The shared-frame weight (a drone's n observations of one tag each carry n times the
frame covariance, `build._world_obs`) needs n: the batch job uses the count at its cut,
the foreground the count so far (so between epochs a drone's tag is at most
1 + ln((n + m) / n) frames' worth after m new observations; the next epoch restores 1).

Merges go through `merge_log` (droneswarm.world.mergelog) when one is given: every solve
is recorded by the key of its inputs, and a replay given the recorded ones reuses them.

Determinism. A version is a function of its inputs and of the two decisions it was built
with (start a merge, adopt the merge started at version u), given the versions before
it. The supervisor records the decisions and each drone's event count per version, so a
replay rebuilds every version bit for bit (`droneswarm.swarm.cuts`). The final world
model is still `build_world` of the whole set.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from droneswarm.errors import DroneswarmError
from droneswarm.fusion import Ledger
from droneswarm.geo import GeoOrigin
from droneswarm.mavlink.events import Observation
from droneswarm.world.build import (
    BatchState,
    BuildSettings,
    DroneFrame,
    MergeResult,
    MergeRunner,
    TargetState,
    WorldBuild,
    _direct,
    _targets,
    _world_obs_many,
    assemble,
    batch_state,
    quarantined_drones,
)
from droneswarm.world.mergelog import MergeLog, Solved
from droneswarm.world.records import DroneInputs


class WorldStreamError(DroneswarmError):
    """A world version could not be built from the inputs it was given."""


@dataclass
class Epoch:
    """A finished batch job: its state and, per framed drone, how much of its input it
    consumed (observations, and tag observations per tag for the shared-frame weight)."""

    started_version: int
    state: BatchState
    consumed: dict[int, int]
    n_same: dict[tuple[int, int], int]


PARENT_POLL_S = 0.5  # how often the merge process checks that its parent still lives


def exit_with_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """Merge-process initializer: exit when the supervisor's process is gone.

    A supervisor killed outright (SIGKILL, a crash; SIGTERM where nothing handles it)
    never runs close(), and a spawned pool worker would wait on its pipe forever (an
    orphan found after a killed bench run). A daemon thread polls the parent pid (a dead
    parent's children are re-parented) and ends the process, a solve in progress
    included: its result has nobody to go to.
    """
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _run_epoch(inputs: Mapping[int, DroneInputs], build: BuildSettings, version: int,
               run_merge: MergeRunner = _direct) -> Epoch:
    st = batch_state(inputs, fusion_config=build.fusion, mapping_config=build.mapping,
                     config=build.world, run_merge=run_merge)
    consumed: dict[int, int] = {}
    n_same: dict[tuple[int, int], int] = {}
    for s in sorted(st.frames):
        obs = inputs[s].observations
        consumed[s] = len(obs)
        for o in obs:
            if o.kind == "tag":
                n_same[(s, o.object_id)] = n_same.get((s, o.object_id), 0) + 1
    return Epoch(version, st, consumed, n_same)


class TagBatches:
    """Which of a version's new tag observations go into the ledger now.

    The ledger re-gates a key it is given new rows for from all of that key's rows, so
    adding every new observation at every version costs the rows of every seen key, per
    version: it grows with the flight. Instead a key's new observations wait until they
    are at least `fraction` of the rows the ledger holds for it (a key new to the ledger,
    or fraction 0, takes them at once). A key then costs its rows once per `fraction` of
    growth, so a version costs about (keys x new rows per key) / fraction: flat over the
    flight. What waits is at most that fraction of a landmark's evidence, and only until
    the next epoch: an adopted batch merge holds every observation to its cut, and the
    ones after it are read again (`reset`). Deterministic: a function of the observations
    in arrival order and the epochs, so a replay with the same cuts and decisions defers
    the same rows.
    """

    def __init__(self, fraction: float) -> None:
        self.fraction = fraction
        self.held: dict[int, int] = {}  # tag id -> rows the ledger holds (framed drones)
        self.pending: dict[int, list[tuple[int, Observation, int]]] = {}

    @property
    def n_pending(self) -> int:
        return sum(len(v) for v in self.pending.values())

    def reset(self, n_same: Mapping[tuple[int, int], int]) -> None:
        """A new epoch: its ledger holds n_same[(sysid, tag)] rows; nothing pends."""
        self.held = {}
        for (_s, tag), n in sorted(n_same.items()):
            self.held[tag] = self.held.get(tag, 0) + n
        self.pending = {}

    def take(self, new: list[tuple[int, Observation, int]]
             ) -> list[tuple[int, Observation, int]]:
        """Queue `new` (sysid, observation, shared-frame count; arrival order) and return
        the rows of the keys that are due, in (tag id, arrival) order."""
        for row in new:
            self.pending.setdefault(row[1].object_id, []).append(row)
        out: list[tuple[int, Observation, int]] = []
        for tag in sorted(self.pending):
            rows = self.pending[tag]
            held = self.held.get(tag, 0)
            if held == 0 or len(rows) >= self.fraction * held:
                out += rows
                self.held[tag] = held + len(rows)
                del self.pending[tag]
        return out


@dataclass
class StreamStats:
    """What the last step did (for benchmarks and the live table)."""

    new_tags: int = 0
    new_targets: int = 0
    epochs_adopted: int = 0
    merges_started: int = 0
    catch_up: int = 0  # observations fused right after the last adoption
    targets_rebuilt: int = 0  # trackers rebuilt because the quarantined set changed
    tags_pending: int = 0  # tag observations framed, not in the ledger yet (see TagBatches)


@dataclass
class WorldStream:
    """See the module docstring. Owns one merge thread (and, with merge_process, one
    process that runs the GTSAM solves: they hold the GIL, which would stall the event
    loop for the length of a solve): use as a context manager or call close()."""

    origin: GeoOrigin
    build: BuildSettings = field(default_factory=BuildSettings)
    merge_process: bool = False
    frames: dict[int, DroneFrame] = field(default_factory=dict)
    ledger: Ledger = field(init=False)
    targets: TargetState = field(default_factory=TargetState)
    targets_without: frozenset[int] = frozenset()  # the drones the trackers leave out
    merge: MergeResult | None = None
    exclude: frozenset[int] = frozenset()
    invalid: dict[int, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    consumed: dict[int, int] = field(default_factory=dict)
    n_same: dict[tuple[int, int], int] = field(default_factory=dict)
    tag_batch_fraction: float = 0.1  # see TagBatches (0: every tag at the next version)
    batches: TagBatches = field(init=False)
    stats: StreamStats = field(default_factory=StreamStats)
    _job: Future[Epoch] | None = None
    _job_version: int | None = None
    merge_log: MergeLog | None = None  # records (and on replay reuses) every merge
    _executor: ThreadPoolExecutor | None = None
    _process: ProcessPoolExecutor | None = None
    _process_lock: threading.Lock = field(default_factory=threading.Lock)
    _closed: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.tag_batch_fraction < 1.0:
            raise WorldStreamError(f"tag_batch_fraction must be in [0, 1), got "
                                   f"{self.tag_batch_fraction}")
        self.ledger = Ledger(self.build.fusion)
        self.batches = TagBatches(self.tag_batch_fraction)

    def __enter__(self) -> WorldStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the merge process (a solve in progress is abandoned), then the thread."""
        with self._process_lock:
            pool, self._process, self._closed = self._process, None, True
        if pool is not None:  # a solve in progress is not waited for: stop it
            procs = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                proc.terminate()
            for proc in procs:
                proc.join(timeout=10.0)
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None

    # ---- the background merge ---------------------------------------------------------
    @property
    def merge_pending(self) -> bool:
        """A merge was started and not adopted yet."""
        return self._job is not None

    @property
    def merge_done(self) -> bool:
        """The pending merge has finished (adopting it would not wait)."""
        return self._job is not None and self._job.done()

    @property
    def merge_version(self) -> int | None:
        """The version the pending merge was started at."""
        return self._job_version

    def _start(self, inputs: Mapping[int, DroneInputs], version: int) -> None:
        if self._job is not None:
            raise WorldStreamError(f"version {version}: a merge (started at version "
                                   f"{self._job_version}) is still pending")
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="merge")
        self._job = self._executor.submit(_run_epoch, dict(inputs), self.build, version,
                                          self._runner())
        self._job_version = version
        self.stats.merges_started += 1

    def _runner(self) -> MergeRunner:
        run = self._in_process if self.merge_process else _direct
        return run if self.merge_log is None else self.merge_log.wrap(run)

    def _in_process(self, fn: Callable[..., Solved], *args: object
                    ) -> Solved:
        """Solve in the merge process, started at the first solve (a replay that reuses
        every merge never starts it)."""
        with self._process_lock:
            if self._closed:
                raise WorldStreamError("the world stream is closed: no merge process")
            if self._process is None:
                self._process = ProcessPoolExecutor(
                    max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                    initializer=exit_with_parent, initargs=(os.getpid(),))
            pool = self._process
        return pool.submit(fn, *args).result()

    def _adopt(self, version: int) -> None:
        job = self._job
        if job is None:
            raise WorldStreamError(f"version {version}: no merge to adopt")
        self._job, self._job_version = None, None
        ep = job.result()  # waits when the merge is not done (replay of a live decision)
        st = ep.state
        self.frames, self.ledger, self.targets = dict(st.frames), st.ledger, st.targets
        self.targets_without = st.faulty
        self.merge, self.exclude, self.notes = st.merge, st.exclude, st.notes
        self.invalid = dict(st.invalid)
        self.consumed, self.n_same = dict(ep.consumed), dict(ep.n_same)
        self.batches.reset(ep.n_same)  # the pending rows are in the epoch or re-read now
        self.stats.epochs_adopted += 1

    # ---- one version ------------------------------------------------------------------
    def step(self, inputs: Mapping[int, DroneInputs], *, version: int, adopt: bool = False,
             start_merge: bool = False, sync_merge: bool = False) -> WorldBuild:
        """The world model of `inputs` (each drone's copy at or after the previous
        version's): adopt the pending merge first if asked, fuse what is new, start a
        merge on these inputs if asked. sync_merge: instead, drop any pending merge
        (never adopted) and merge these inputs now, as a batch build would (what an
        on-demand version that a planner acts on does). Raises WorldStreamError on
        inputs that go back."""
        for s, inp in inputs.items():
            if inp.n_observations < self.consumed.get(s, 0):
                raise WorldStreamError(
                    f"version {version}: drone {s} has {inp.n_observations} observations, "
                    f"fewer than the {self.consumed[s]} already fused")
        if sync_merge:
            if adopt or start_merge:
                raise WorldStreamError(f"version {version}: sync_merge excludes adopt and "
                                       f"start_merge")
            self._job, self._job_version = None, None  # its result is never used
            done: Future[Epoch] = Future()
            done.set_result(_run_epoch(dict(inputs), self.build, version, self._runner()))
            self._job, self._job_version = done, version
            adopt = True
        if adopt:
            self._adopt(version)
        self._fuse_new(inputs, catch_up=adopt)
        if start_merge:
            self._start(inputs, version)
        return assemble(inputs, origin=self.origin, version=version, frames=self.frames,
                        ledger=self.ledger, targets=self.targets.estimates(), merge=self.merge,
                        exclude=self.exclude, invalid=self.invalid, notes=self.notes)

    def _fuse_new(self, inputs: Mapping[int, DroneInputs], *, catch_up: bool) -> None:
        """Fuse what is new: the tags first (they decide who is quarantined), then the
        target sightings of drones not quarantined now. When the quarantined set has
        changed since the trackers were built, the trackers are rebuilt from every framed,
        trusted drone's sightings, as the batch build does (`build._targets`): a drone
        quarantined between epochs takes its earlier sightings out of the track at once,
        not at the next adoption, and a cleared one brings them back."""
        cfg, fusion = self.build.world, self.build.fusion
        new_tags: list[tuple[int, Observation, int]] = []
        new_targets: list[tuple[int, Observation]] = []
        for s in sorted(inputs):
            frame = self.frames.get(s)
            if frame is None:
                continue
            inp = inputs[s]
            for obs in inp.observations_since(self.consumed.get(s, 0)):
                if obs.kind == "tag":
                    k = (s, obs.object_id)
                    n = self.n_same[k] = self.n_same.get(k, 0) + 1
                    new_tags.append((s, obs, n))
                elif obs.kind == "target":
                    new_targets.append((s, obs))
            self.consumed[s] = inp.n_observations
        ready = self.batches.take(new_tags)
        self._add_tags(ready)
        self.stats.tags_pending = self.batches.n_pending
        faulty = quarantined_drones(self.ledger)
        kept = [(s, obs) for s, obs in new_targets if s not in faulty]
        if faulty != self.targets_without:
            self.targets = _targets(inputs, self.frames, fusion, cfg, faulty)
            self.targets_without = faulty
            self.stats.targets_rebuilt += 1
        else:
            for s, obs in kept:
                self.targets.add(s, obs, self.frames[s], fusion, cfg)
        targets = len(kept)
        self.stats.new_tags, self.stats.new_targets = len(new_tags), targets
        if catch_up:
            self.stats.catch_up = len(new_tags) + targets

    def _add_tags(self, new: list[tuple[int, Observation, int]]) -> None:
        """The version's new tag observations (sysid, observation, shared-frame count),
        framed and added as one columnar batch: one ledger insert per version, not one
        per observation (an insert looks up the held ids of its sources, which grow with
        the flight). The ledger's beliefs are functions of its set, so batching changes
        no bit of them. Refused rows are counted per drone."""
        if not new:
            return
        means, covs = _world_obs_many(new, self.frames, self.build.world)
        res = self.ledger.add_arrays(
            np.array([s for s, _o, _n in new], dtype=np.int64),
            np.array([o.seq for _s, o, _n in new], dtype=np.int64),
            np.array([o.time_us for _s, o, _n in new], dtype=np.int64),
            [("tag", o.object_id) for _s, o, _n in new], means, covs)
        for err in res.errors:
            src = int(err.source) if isinstance(err.source, int | np.integer) else -1
            self.invalid[src] = self.invalid.get(src, 0) + 1
