"""WorldStream: world versions whose cost follows what changed, not the flight so far.

A version is built in two parts, and a merge is taken in by a third:

- foreground (`step`, every version): the contributions that are new since the previous
  version (each drone's observations past the count it had, drones in sysid order,
  observations in seq order) are moved into the world frame with the frames of the
  current *epoch* and added to one persistent Ledger and persistent TargetTrackers (the
  epoch's `Fold`, droneswarm.world.fold); the world model is read out of them. A tag
  key's new observations go to the ledger once they are `tag_batch_fraction` (10 %) of
  its rows (`TagBatches`: the ledger re-gates a key from all its rows, so feeding every
  key every version grew with the flight). Its cost is the new observations plus one
  pass over the drones and the keys given rows;
- background (`start_merge`, every few seconds of receipt time): the full robust batch
  build (`batch_state`: GPS frames, the robust pose-graph merge with its consistency
  tests and quarantine exclusion, a ledger and trackers rebuilt from the whole set with
  those frames) runs in its own thread on the version's immutable inputs. It becomes the
  new epoch when a later version adopts it (`adopt`): the foreground takes its frames,
  ledger and trackers and catches up with the observations received since its cut.
- advance (`advance`, the first version after the merge finished): the merge thread
  folds the finished merge up to that version's inputs (a long merge's catch-up: at 64
  drones tens of thousands of looks, seconds of CPU that held up the adopting version
  and every pose behind it), while the foreground goes on building versions on the old
  epoch; the version that adopts it then only folds what came after. A merge may be
  advanced again (from its last advance) when that one took long.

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

A merge that fails (the solver's own error; with merge_process, a process that died or a
solve stopped past its timeout: `merge_timeout`) is a merge whose result is None and
whose reason says why, recorded like any other (a replay reuses the failure). It is not
adopted while the current epoch holds a merge: a version that would adopt it keeps the
current epoch, frames and all, and adds the failure to its notes
(`StreamStats.merges_failed`); GPS-denied drones go on riding on odometry from their last
merged pose until a merge succeeds.

Merges go through `merge_log` (droneswarm.world.mergelog) when one is given: every solve
is recorded by the key of its inputs, and a replay given the recorded ones reuses them.

Determinism. A version is a function of its inputs and of the decisions it was built
with (start a merge, advance the pending merge to these inputs, adopt the merge started
at version u, take the trackers rebuilt since version u: `Fold.fuse_new` starts such a
rebuild off this thread when the quarantined set changes), given the versions before it.
The supervisor records the decisions and each drone's event count per version
(`droneswarm.world.versions`), so a replay rebuilds every version bit for bit. The final
world model is still `build_world` of the whole set.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

from droneswarm.errors import DroneswarmError
from droneswarm.geo import GeoOrigin
from droneswarm.world.build import (
    MERGE_FAILED,
    BatchState,
    BuildSettings,
    MergeRunner,
    TargetState,
    WorldBuild,
    _direct,
    assemble,
    batch_state,
)
from droneswarm.world.fold import Fold
from droneswarm.world.mergelog import MergeLog, Solved
from droneswarm.world.records import DroneInputs
from droneswarm.world.solver_process import SolverProcess, SolverProcessError, SolverTimeoutError

log = logging.getLogger(__name__)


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
    never runs close(); the merge process sees its pipe's end of file only between
    solves, and a pool worker waited on its pipe forever (an orphan found after a killed
    bench run). A daemon thread polls the parent pid (a dead parent's children are
    re-parented) and ends the process, a solve in progress included: its result has
    nobody to go to.
    """
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(0)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def merge_process_init(parent_pid: int, nice: int) -> None:
    """Merge-process initializer: lower its priority by `nice` (its solves then take what
    the world thread and the links leave of a shared core, instead of competing with
    them), and exit with the parent (`exit_with_parent`)."""
    if nice > 0:
        os.nice(nice)
    exit_with_parent(parent_pid)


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


@dataclass
class StreamStats:
    """What the last step did (for benchmarks and the live table)."""

    new_tags: int = 0
    new_targets: int = 0
    epochs_adopted: int = 0
    merges_started: int = 0
    catch_up: int = 0  # observations the last adopting version fused itself
    catch_up_background: int = 0  # ... the merge thread fused for it (its advance)
    merges_advanced: int = 0
    targets_rebuilt: int = 0  # trackers rebuilt because the quarantined set changed
    tags_pending: int = 0  # tag observations framed, not in the ledger yet (see TagBatches)
    merge_process_restarts: int = 0  # the merge process died and a new one was started
    merge_timeouts: int = 0  # solves stopped past their timeout (their process with them)
    merges_failed: int = 0  # failed merges not adopted: the epoch before was kept
    longest_solve_s: float = 0.0  # of the solves answered in the merge process (wall s)




@dataclass
class Advanced:
    """A finished merge, folded by the merge thread up to the inputs of a later version
    (`WorldStream.step(advance=True)`): the Fold an adoption takes as it is. fused: the
    looks and sightings its advances fused, in all."""

    started_version: int
    advanced_version: int
    fold: Fold
    fused: int
    failed: str = ""  # the merge failed (BatchState.merge_failed)


def _advance(job: Future[Epoch] | Future[Advanced], inputs: Mapping[int, DroneInputs],
             build: BuildSettings, tag_batch_fraction: float, version: int) -> Advanced:
    """Merge thread: the epoch's Fold (or the Fold of the advance before: a merge may be
    advanced again while its advance took long) with `inputs` folded in, as an adoption
    at `version` would fold them. The thread runs its jobs in order, so `job` is done."""
    done = job.result()
    if isinstance(done, Advanced):
        fold, fused = done.fold, done.fused
    else:
        fold = Fold.of_epoch(done.state, done.consumed, done.n_same, tag_batch_fraction)
        fused = 0
    folded = fold.fuse_new(inputs, build)
    return Advanced(done.started_version, version, fold,
                    fused + folded.new_tags + folded.new_targets, _failed(done))


def _failed(done: Epoch | Advanced) -> str:
    """Why the merge of a finished epoch (or of its advance) failed, or ""."""
    return done.failed if isinstance(done, Advanced) else done.state.merge_failed


@dataclass
class WorldStream:
    """See the module docstring. Owns one merge thread (and, with merge_process, one
    process that runs the GTSAM solves: they hold the GIL, which would stall the event
    loop for the length of a solve): use as a context manager or call close()."""

    origin: GeoOrigin
    build: BuildSettings = field(default_factory=BuildSettings)
    merge_process: bool = False
    merge_nice: int = 10  # the merge process's niceness above this process's (0: same)
    # a solve in the merge process is stopped when it has not answered within
    # max(merge_timeout_s, merge_timeout_factor x the longest solve so far) (None: never)
    merge_timeout_s: float | None = 60.0
    merge_timeout_factor: float = 10.0
    tag_batch_fraction: float = 0.1  # see TagBatches (0: every tag at the next version)
    fold: Fold = field(init=False)  # the current epoch's, with what was fused since
    stats: StreamStats = field(default_factory=StreamStats)
    merge_log: MergeLog | None = None  # records (and on replay reuses) every merge
    _job: Future[Epoch] | None = None
    _job_version: int | None = None
    _advance: Future[Advanced] | None = None  # the pending merge, folded further
    # rebuild the trackers, when the quarantined set changes, in a thread of their own and
    # take them at a later version (`retrack`); False: at once, in the version that saw
    # the change (what logs written before this option replay with)
    background_retrack: bool = True
    _executor: ThreadPoolExecutor | None = None
    _retracker: ThreadPoolExecutor | None = None
    _process: SolverProcess | None = None
    _process_lock: threading.Lock = field(default_factory=threading.Lock)
    _closed: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.tag_batch_fraction < 1.0:
            raise WorldStreamError(f"tag_batch_fraction must be in [0, 1), got "
                                   f"{self.tag_batch_fraction}")
        if not 0 <= self.merge_nice <= 19:
            raise WorldStreamError(f"merge_nice must be in 0..19, got {self.merge_nice}")
        if self.merge_timeout_s is not None and not self.merge_timeout_s > 0:
            raise WorldStreamError(f"merge_timeout_s must be > 0 or None, got "
                                   f"{self.merge_timeout_s}")
        if not self.merge_timeout_factor >= 1:
            raise WorldStreamError(f"merge_timeout_factor must be >= 1, got "
                                   f"{self.merge_timeout_factor}")
        self.fold = Fold.empty(self.build.fusion, self.tag_batch_fraction)

    def __enter__(self) -> WorldStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the merge process (a solve in progress is abandoned), then the thread."""
        with self._process_lock:
            proc, self._process, self._closed = self._process, None, True
        if proc is not None:  # a solve in progress is not waited for: stop it
            proc.close()
        for ex in (self._executor, self._retracker):
            if ex is not None:
                ex.shutdown(wait=True, cancel_futures=True)
        self._executor = self._retracker = None

    # ---- the background merge ---------------------------------------------------------
    @property
    def merge_pending(self) -> bool:
        """A merge was started and not adopted yet."""
        return self._job is not None

    @property
    def merge_done(self) -> bool:
        """The pending merge, and its advance if it was given one, have finished
        (adopting it, or advancing it, would not wait)."""
        job = self._advance if self._advance is not None else self._job
        return job is not None and job.done()

    @property
    def merge_advanced(self) -> bool:
        """The pending merge is being (or has been) folded up to a later version."""
        return self._advance is not None

    @property
    def merge_version(self) -> int | None:
        """The version the pending merge was started at."""
        return self._job_version

    @property
    def retrack_version(self) -> int | None:
        """The version a pending rebuild of the trackers was started at (None: none)."""
        r = self.fold.retrack
        return None if r is None else r.version

    @property
    def retrack_done(self) -> bool:
        """A rebuild of the trackers is pending and finished (taking it would not wait)."""
        r = self.fold.retrack
        return r is not None and r.job.done()

    def _retrack_submit(self, fn: Callable[..., TargetState], *args: object
                        ) -> Future[TargetState]:
        if self._retracker is None:
            self._retracker = ThreadPoolExecutor(max_workers=1,
                                                 thread_name_prefix="retrack")
        return self._retracker.submit(fn, *args)

    def _pool(self) -> ThreadPoolExecutor:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="merge")
        return self._executor

    def _start(self, inputs: Mapping[int, DroneInputs], version: int) -> None:
        assert self._job is None  # refused by _check_decisions
        self._job = self._pool().submit(_run_epoch, dict(inputs), self.build, version,
                                        self._runner())
        self._job_version = version
        self.stats.merges_started += 1

    def _check_decisions(self, version: int, adopt: bool, advance: bool, start_merge: bool,
                         sync_merge: bool, retrack: bool) -> None:
        """Refuse, before anything is changed, decisions the pending merge or rebuild does
        not fit (the one place `step`'s decisions are checked)."""
        if retrack and (adopt or sync_merge or self.fold.retrack is None):
            raise WorldStreamError(f"version {version}: no rebuild of the trackers to take"
                                   + (" (an adoption replaces them)" if adopt or sync_merge
                                      else ""))
        if sync_merge:
            if adopt or start_merge or advance:
                raise WorldStreamError(f"version {version}: sync_merge excludes adopt, "
                                       f"advance and start_merge")
            return  # it replaces any pending merge with its own and adopts that
        if adopt and self._job is None:
            raise WorldStreamError(f"version {version}: no merge to adopt")
        if advance:
            if adopt:
                raise WorldStreamError(f"version {version}: adopt and advance exclude each "
                                       f"other (an adopted merge is no longer pending)")
            if self._job is None:
                raise WorldStreamError(f"version {version}: no pending merge to advance")
        if start_merge and self._job is not None and not adopt:
            raise WorldStreamError(f"version {version}: a merge (started at version "
                                   f"{self._job_version}) is still pending")

    def _advance_to(self, inputs: Mapping[int, DroneInputs], version: int) -> None:
        job = self._job
        assert job is not None  # refused by _check_decisions
        prev: Future[Epoch] | Future[Advanced] = (self._advance if self._advance is not None
                                                  else job)
        self._advance = self._pool().submit(_advance, prev, dict(inputs), self.build,
                                            self.tag_batch_fraction, version)
        self.stats.merges_advanced += 1

    def _runner(self) -> MergeRunner:
        run = self._in_process if self.merge_process else _direct
        return run if self.merge_log is None else self.merge_log.wrap(run)

    @property
    def merge_timeout(self) -> float | None:
        """Seconds the next solve in the merge process may take before it is stopped:
        merge_timeout_s, or merge_timeout_factor x the longest solve so far when that is
        more (a merge grows with the flight; a hung one does not answer at all)."""
        if self.merge_timeout_s is None:
            return None
        return max(self.merge_timeout_s,
                   self.merge_timeout_factor * self.stats.longest_solve_s)

    def _in_process(self, fn: Callable[..., Solved], *args: object
                    ) -> Solved:
        """Solve in the merge process, started at the first solve (a replay that reuses
        every merge never starts it) and again after it died (killed by the system for
        memory, a crash in the solver) or was stopped past its timeout (`merge_timeout`):
        the solve it was running is a failed merge (None and why), the next gets a new
        process."""
        with self._process_lock:
            if self._closed:
                raise WorldStreamError("the world stream is closed: no merge process")
            if self._process is not None and not self._process.alive:
                log.warning("the merge process (pid %s) ended: starting a new one",
                            self._process.pid)
                self._process.close()
                self._process = None
                self.stats.merge_process_restarts += 1
            if self._process is None:
                self._process = SolverProcess(merge_process_init, (os.getpid(), self.merge_nice),
                                              name="droneswarm-merge")
            proc = self._process
        timeout_s = self.merge_timeout
        t0 = time.monotonic()
        try:
            result: Solved = proc.call(fn, *args, timeout_s=timeout_s)
        except SolverTimeoutError as exc:
            with self._process_lock:
                if self._process is proc:  # stopped: the next solve starts a new one
                    self._process = None
                self.stats.merge_timeouts += 1
            proc.close()  # its pipe (the process is already stopped)
            log.warning("merge stopped: %s", exc)
            return None, f"{MERGE_FAILED}{exc}"
        except SolverProcessError as exc:
            if self._closed:  # closing: nobody adopts it
                raise WorldStreamError(f"merge not solved: {exc}") from exc
            log.warning("merge lost: %s", exc)
            return None, f"{MERGE_FAILED}{exc}"
        self.stats.longest_solve_s = max(self.stats.longest_solve_s, time.monotonic() - t0)
        return result

    @property
    def merge_process_pid(self) -> int | None:
        """The merge process's pid while it runs (None: not started, or closed)."""
        proc = self._process
        return proc.pid if proc is not None and proc.alive else None

    def _adopt(self, version: int) -> None:
        """The pending merge becomes the epoch: its Fold as the merge thread advanced it,
        or the merge's own (waits when it is not done: replay of a live decision)."""
        job, adv = self._job, self._advance
        assert job is not None  # refused by _check_decisions
        self._job, self._job_version, self._advance = None, None, None
        done: Advanced | Epoch = adv.result() if adv is not None else job.result()
        failed = _failed(done)
        if failed and self.fold.merge is not None:
            # a failed merge would take every merged drone's frame away: keep this epoch
            # (the module docstring), and say why in its notes
            kept = tuple(n for n in self.fold.notes if not n.startswith(MERGE_FAILED))
            self.fold.notes = (*kept, f"{failed} (not adopted: the world keeps the last "
                               f"merge that solved)")
            self.stats.merges_failed += 1
            self.stats.catch_up_background = 0
            log.warning("a failed merge was not adopted; the last merge is kept: %s", failed)
            return
        if isinstance(done, Advanced):
            self.fold = done.fold
            self.stats.catch_up_background = done.fused
        else:
            self.fold = Fold.of_epoch(done.state, done.consumed, done.n_same,
                                      self.tag_batch_fraction)
            self.stats.catch_up_background = 0
        self.stats.epochs_adopted += 1

    # ---- one version ------------------------------------------------------------------
    def step(self, inputs: Mapping[int, DroneInputs], *, version: int, adopt: bool = False,
             start_merge: bool = False, sync_merge: bool = False, advance: bool = False,
             retrack: bool = False) -> WorldBuild:
        """The world model of `inputs` (each drone's copy at or after the previous
        version's): adopt the pending merge first if asked, fuse what is new, advance
        the pending merge to these inputs in the merge thread if asked (so the version
        that adopts it later only fuses what came after), start a merge on these inputs
        if asked. sync_merge: instead, drop any pending merge (never adopted) and merge
        these inputs now, as a batch build would (what an on-demand version that a
        planner acts on does). retrack: first take the pending rebuild of the trackers
        (`Fold.fuse_new`; with background_retrack it is started by the version whose
        quarantined set changed). Raises WorldStreamError on inputs that go back and on
        decisions that do not fit the pending merge or rebuild."""
        for s, inp in inputs.items():
            if inp.n_observations < self.fold.consumed.get(s, 0):
                raise WorldStreamError(
                    f"version {version}: drone {s} has {inp.n_observations} observations, "
                    f"fewer than the {self.fold.consumed[s]} already fused")
        self._check_decisions(version, adopt, advance, start_merge, sync_merge, retrack)
        if sync_merge:
            # a pending merge or advance is never used
            self._job, self._job_version, self._advance = None, None, None
            done: Future[Epoch] = Future()
            done.set_result(_run_epoch(dict(inputs), self.build, version, self._runner()))
            self._job, self._job_version = done, version
            adopt = True
        if retrack:
            self.fold.take_retrack(inputs, self.build)
        if adopt:
            self._adopt(version)
        folded = self.fold.fuse_new(
            inputs, self.build, version=version,
            retracker=self._retrack_submit if self.background_retrack else None)
        self.stats.new_tags, self.stats.new_targets = folded.new_tags, folded.new_targets
        self.stats.tags_pending = folded.pending
        self.stats.targets_rebuilt += folded.rebuilt
        if adopt:
            self.stats.catch_up = folded.new_tags + folded.new_targets
        if advance:
            self._advance_to(inputs, version)
        if start_merge:
            self._start(inputs, version)
        f = self.fold
        return assemble(inputs, origin=self.origin, version=version, frames=f.frames,
                        ledger=f.ledger, targets=f.targets.estimates(), merge=f.merge,
                        exclude=f.exclude, invalid=f.invalid, notes=f.notes)
