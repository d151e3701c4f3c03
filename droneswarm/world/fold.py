"""Fold: the state a world stream fuses new contributions into between two epochs.

An epoch (a finished background batch build) gives the frames, the ledger and the target
trackers of the whole set up to its cut. Each later version folds in what its inputs
hold past the counts consumed so far (`Fold.fuse_new`: drones in sysid order,
observations in seq order, framed with the epoch's frames). The foreground folds every
version into the current epoch's Fold; the merge thread can fold a finished epoch up to
a later version's inputs before the foreground adopts it (`WorldStream`'s advance), so
the version that adopts only folds what arrived since. Both are the same function of the
epoch and the inputs folded, in the same steps, so a replay that takes the same steps
gets the same bits.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np

from droneswarm.fusion import FusionConfig, Ledger
from droneswarm.mavlink.events import Observation
from droneswarm.world.build import (
    BatchState,
    BuildSettings,
    DroneFrame,
    MergeResult,
    TargetState,
    _targets,
    _world_obs_many,
    quarantined_drones,
)
from droneswarm.world.records import DroneInputs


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


Retracker = Callable[..., "Future[TargetState]"]  # runs _targets(...) off this thread


@dataclass(frozen=True)
class Retrack:
    """Trackers being rebuilt off the world thread because the quarantined set changed:
    started at `version` from inputs holding `counts` observations per drone, without
    the drones in `faulty`."""

    version: int
    faulty: frozenset[int]
    counts: dict[int, int]
    job: Future[TargetState]


@dataclass(frozen=True)
class Folded:
    """What one `Fold.fuse_new` did: tag looks read (framed drones), target sightings
    added, whether the trackers were rebuilt, tag looks still pending."""

    new_tags: int
    new_targets: int
    rebuilt: bool
    pending: int


@dataclass
class Fold:
    """See the module docstring. consumed: sysid -> observations read (framed drones);
    n_same: (sysid, tag) -> that drone's looks at the tag so far (the shared-frame
    weight's count); targets_without: the drones the trackers leave out."""

    ledger: Ledger
    batches: TagBatches
    frames: dict[int, DroneFrame] = field(default_factory=dict)
    targets: TargetState = field(default_factory=TargetState)
    targets_without: frozenset[int] = frozenset()
    merge: MergeResult | None = None
    exclude: frozenset[int] = frozenset()
    invalid: dict[int, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    consumed: dict[int, int] = field(default_factory=dict)
    n_same: dict[tuple[int, int], int] = field(default_factory=dict)
    retrack: Retrack | None = None  # a rebuild of the trackers not taken yet

    @classmethod
    def empty(cls, fusion: FusionConfig, tag_batch_fraction: float) -> Fold:
        """Before the first epoch: nothing is framed."""
        return cls(Ledger(fusion), TagBatches(tag_batch_fraction))

    @classmethod
    def of_epoch(cls, st: BatchState, consumed: Mapping[int, int],
                 n_same: Mapping[tuple[int, int], int], tag_batch_fraction: float) -> Fold:
        """The Fold of a finished batch build (it takes the build's ledger and trackers:
        the build is not used again)."""
        batches = TagBatches(tag_batch_fraction)
        batches.reset(n_same)
        return cls(st.ledger, batches, dict(st.frames), st.targets, st.faulty, st.merge,
                   st.exclude, dict(st.invalid), st.notes, dict(consumed), dict(n_same))

    def fuse_new(self, inputs: Mapping[int, DroneInputs], build: BuildSettings, *,
                 version: int = 0, retracker: Retracker | None = None) -> Folded:
        """Fuse what is new: the tags first (they decide who is quarantined), then the
        target sightings of drones not quarantined now. When the quarantined set has
        changed since the trackers were built, the trackers are rebuilt from every framed,
        trusted drone's sightings, as the batch build does (`build._targets`): a drone
        quarantined between epochs takes its earlier sightings out of the track, and a
        cleared one brings them back, without waiting for the next adoption.

        Without `retracker` the rebuild is done here. With one, it is handed to it (a
        rebuild walks every sighting of the flight: 0.4-1 s at 64 drones after a few
        minutes) and recorded as `retrack`; until a later version takes it
        (`take_retrack`), new sightings of the drones trusted now go to the current
        trackers. A change while one is pending hands over a new rebuild, and the older
        one is never taken."""
        cfg, fusion = build.world, build.fusion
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
        self._add_tags(self.batches.take(new_tags), build)
        faulty = quarantined_drones(self.ledger)
        kept = [(s, obs) for s, obs in new_targets if s not in faulty]
        wanted = self.retrack.faulty if self.retrack is not None else self.targets_without
        rebuilt = faulty != wanted
        if rebuilt:
            if retracker is None:
                self.targets = _targets(inputs, self.frames, fusion, cfg, faulty)
                self.targets_without, self.retrack = faulty, None
                return Folded(len(new_tags), len(kept), rebuilt, self.batches.n_pending)
            self.retrack = Retrack(
                version, faulty, {s: inputs[s].n_observations for s in sorted(inputs)},
                retracker(_targets, dict(inputs), dict(self.frames), fusion, cfg, faulty))
        for s, obs in kept:
            self.targets.add(s, obs, self.frames[s], fusion, cfg)
        return Folded(len(new_tags), len(kept), rebuilt, self.batches.n_pending)

    def take_retrack(self, inputs: Mapping[int, DroneInputs], build: BuildSettings
                     ) -> int:
        """Take the pending rebuild (waits for it when it is not done: a replay of a live
        decision) and add to it the sightings fused since it started, of the drones it
        keeps; returns the version it was started at."""
        r = self.retrack
        if r is None:
            raise ValueError("no rebuild of the trackers is pending")
        self.retrack = None
        targets = r.job.result()
        cfg, fusion = build.world, build.fusion
        for s in sorted(self.frames):
            if s in r.faulty or s not in inputs:
                continue
            inp = inputs[s]
            end = min(self.consumed.get(s, 0), inp.n_observations)
            for o in inp.observations_list[r.counts.get(s, 0):end]:
                if o.kind == "target":
                    targets.add(s, o, self.frames[s], fusion, cfg)
        self.targets, self.targets_without = targets, r.faulty
        return r.version

    def _add_tags(self, new: list[tuple[int, Observation, int]], build: BuildSettings
                  ) -> None:
        """The version's new tag observations (sysid, observation, shared-frame count),
        framed and added as one columnar batch: one ledger insert per version, not one
        per observation (an insert looks up the held ids of its sources, which grow with
        the flight). The ledger's beliefs are functions of its set, so batching changes
        no bit of them. Refused rows are counted per drone."""
        if not new:
            return
        means, covs = _world_obs_many(new, self.frames, build.world)
        res = self.ledger.add_arrays(
            np.array([s for s, _o, _n in new], dtype=np.int64),
            np.array([o.seq for _s, o, _n in new], dtype=np.int64),
            np.array([o.time_us for _s, o, _n in new], dtype=np.int64),
            [("tag", o.object_id) for _s, o, _n in new], means, covs)
        for err in res.errors:
            src = int(err.source) if isinstance(err.source, int | np.integer) else -1
            self.invalid[src] = self.invalid.get(src, 0) + 1
