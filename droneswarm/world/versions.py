"""Where world versions are cut, and the record that lets a replay rebuild each of them.

Live, versions are cut at fixed points of the input: cut k holds, of every drone, the
events received (rx_time_us, receipt time) before k * interval_us. `CutGrid` keeps, per
drone, the copy of its record taken just before the first event past each grid line, so
a cut does not depend on when the world loop wakes up. An on-demand version
(`build_now`) takes every drone's current record instead.

Whatever the cut, what a version was built from is recorded as one `VersionRecord`:
each drone's count of folded events, and the WorldStream decisions (start a merge,
advance the merge of version u to this version's inputs, adopt the merge of version u,
take the trackers rebuilt since version u, or merge this version's inputs at once:
`sync`). Adapters turn
the same frames into the same events, so a replay that stops each drone's record at the
recorded counts and takes the recorded decisions rebuilds every version bit for bit; the
recorded digest says whether it did.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from droneswarm.errors import DroneswarmError
from droneswarm.world.records import DroneInputs, DroneRecord

TOPIC_WORLD_VERSION = "/swarm/world_version"  # one VersionRecord per published version


class VersionRecordError(DroneswarmError):
    """A recorded version cannot be read or does not match what a replay received."""


@dataclass(frozen=True)
class VersionRecord:
    """How one world version was cut and built. events: (sysid, events folded), sysids
    ascending; adopt: the version whose merge this one adopted (None: none); advance: the
    version whose merge the merge thread folded up to this one's inputs (None: none; logs
    written before advances existed hold none, and their adoptions fold everything);
    retrack: the version whose rebuild of the target trackers (the quarantined set had
    changed) this one took."""

    version: int
    cut_us: int
    kind: str  # "cut" (grid line at cut_us) or "now" (on demand, at cut_us)
    events: tuple[tuple[int, int], ...]
    start_merge: bool
    adopt: int | None
    digest: str  # sha256 of the world model's exact JSON ("" when not computed)
    sync: bool = False  # merged its own inputs and adopted that at once (on-demand builds)
    advance: int | None = None
    retrack: int | None = None  # took the trackers rebuilt from that version's inputs
    background_retrack: bool = False  # the stream rebuilt trackers off its thread (older
    # logs: False, each rebuild was made by the version whose quarantined set changed)

    def to_json(self) -> dict[str, Any]:
        return {"version": self.version, "cut_us": self.cut_us, "kind": self.kind,
                "events": [list(e) for e in self.events], "start_merge": self.start_merge,
                "adopt": self.adopt, "digest": self.digest, "sync": self.sync,
                "advance": self.advance, "retrack": self.retrack,
                "background_retrack": self.background_retrack}

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> VersionRecord:
        try:
            return cls(int(doc["version"]), int(doc["cut_us"]), str(doc["kind"]),
                       tuple((int(s), int(n)) for s, n in doc["events"]),
                       bool(doc["start_merge"]),
                       None if doc["adopt"] is None else int(doc["adopt"]), str(doc["digest"]),
                       bool(doc.get("sync", False)),
                       None if doc.get("advance") is None else int(doc["advance"]),
                       None if doc.get("retrack") is None else int(doc["retrack"]),
                       bool(doc.get("background_retrack", False)))
        except (KeyError, TypeError, ValueError) as exc:
            raise VersionRecordError(f"a recorded world version is malformed ({exc!r}): "
                                     f"{dict(doc)!r:.200}") from None


@dataclass
class _Snap:
    lo: int  # first cut index this copy is valid for
    hi: int  # last cut index
    inputs: DroneInputs


class CutGrid:
    """Per-drone copies at the grid lines k * interval_us (see the module docstring)."""

    def __init__(self, interval_us: int) -> None:
        if interval_us <= 0:
            raise VersionRecordError(f"cut interval must be > 0 us, got {interval_us}")
        self.interval_us = interval_us
        self._cell: dict[int, int] = {}  # sysid -> first cut holding its last folded event
        self._snaps: dict[int, deque[_Snap]] = {}

    def index_of(self, rx_us: int) -> int:
        """The first cut that holds an event received at rx_us."""
        return rx_us // self.interval_us + 1

    def before_event(self, record: DroneRecord, rx_us: int | None) -> None:
        """Call before folding an event received at rx_us (None: no receipt time, the
        event goes with the frame before it)."""
        if rx_us is None:
            return
        k = self.index_of(rx_us)
        cell = self._cell.get(record.sysid)
        if cell is None:
            self._cell[record.sysid] = k
            self._snaps.setdefault(record.sysid, deque()).append(
                _Snap(0, k - 1, record.inputs()))  # before its first event: nothing
            return
        if k > cell:
            self._snaps.setdefault(record.sysid, deque()).append(
                _Snap(cell, k - 1, record.inputs()))
            self._cell[record.sysid] = k

    def at(self, sysid: int, k: int) -> DroneInputs | None:
        """The drone's copy for cut k, or None: every event it folded is in cut k (its
        current record applies once nothing received before the line is still queued)."""
        q = self._snaps.get(sysid)
        while q and q[0].hi < k:
            q.popleft()
        if q and q[0].lo <= k:
            return q[0].inputs
        return None


class ReplayPlan:
    """The recorded versions, as per-drone event counts to stop at."""

    def __init__(self, records: Iterable[VersionRecord]) -> None:
        self.records = sorted(records, key=lambda r: r.version)
        self._by_version = {r.version: r for r in self.records}
        self._targets: dict[int, deque[tuple[int, int]]] = {}
        for r in self.records:
            for s, n in r.events:
                self._targets.setdefault(s, deque()).append((r.version, n))
        self.snaps: dict[int, dict[int, DroneInputs]] = {r.version: {} for r in self.records}

    def sysids(self) -> list[int]:
        return sorted(self._targets)

    def after_event(self, record: DroneRecord) -> list[int]:
        """Take the copies the recorded versions need at this count; returns the
        versions that became complete."""
        q = self._targets.get(record.sysid)
        done: list[int] = []
        while q and q[0][1] <= record.n_events:
            v, n = q.popleft()
            if n < record.n_events:
                raise VersionRecordError(
                    f"version {v}: drone {record.sysid} was recorded at {n} events, the "
                    f"replay went past it to {record.n_events} without stopping")
            snaps = self.snaps[v]
            snaps[record.sysid] = record.inputs()
            if self._complete(v):
                done.append(v)
        return done

    def _complete(self, v: int) -> bool:
        return len(self.snaps[v]) == len(self._by_version[v].events)

    def finish(self, records: Mapping[int, DroneRecord]) -> list[str]:
        """At the end of the input: the counts never reached, as problems (else none)."""
        problems = []
        for s, q in sorted(self._targets.items()):
            if q:
                have = records[s].n_events if s in records else 0
                v, n = q[0]
                problems.append(f"version {v}: drone {s} recorded at {n} events, the "
                                f"replay received {have}")
        return problems
