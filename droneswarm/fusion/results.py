"""Result objects of the ledger: AddResult, Belief, ConflictReport, TrustReport, LedgerStats."""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from droneswarm.fusion.contribution import ContributionId, Source
from droneswarm.fusion.errors import InvalidContributionError

AddStatus = Literal["accepted", "duplicate", "invalid", "equivocation"]
Rule = Literal["information-sum", "covariance-intersection"]


@dataclass(frozen=True)
class AddResult:
    """What Ledger.add did. "accepted" means stored in the set; gating happens per belief.
    "equivocation": the id is held with another content; every version of it is excluded
    from fusion and charged to its source (see TrustReport.equivocated)."""

    status: AddStatus
    id: tuple[object, object]
    error: InvalidContributionError | None = None

    @property
    def equivocated(self) -> bool:
        return self.status == "equivocation"

    @property
    def ok(self) -> bool:
        return self.status == "accepted"

    @property
    def reason(self) -> str:
        return str(self.error) if self.error is not None else self.status

    def raise_for_error(self) -> None:
        if self.error is not None:
            raise self.error


@dataclass(frozen=True)
class AddManyResult:
    accepted: int
    duplicates: int
    invalid: int
    errors: tuple[InvalidContributionError, ...] = ()
    equivocations: int = 0
    equivocated_ids: tuple[tuple[object, int], ...] = ()


def _frozen(a: np.ndarray) -> np.ndarray:
    """Read-only float view; copies only when the array could still be written."""
    if isinstance(a, np.ndarray) and a.dtype == float and not a.flags.writeable:
        return a
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


STATUS_CODES = {"accepted": 0, "rejected": 1, "conflicting": 2, "quarantined": 3}


class IdSource:
    """A key's rows in canonical order and their statuses; the (source, seq) tuples are
    built on first access. codes, seqs: the store's (N,) source-code and seq arrays;
    rows (m,): the key's positions in them; status (m,)."""

    __slots__ = ("_codes", "_seqs", "_rows", "_status", "_names", "_cache")

    def __init__(self, codes: np.ndarray, seqs: np.ndarray, rows: np.ndarray,
                 status: np.ndarray, names: Sequence[Source]) -> None:
        self._codes, self._seqs, self._rows = codes, seqs, rows
        self._status, self._names = status, names
        self._cache: dict[str, tuple[ContributionId, ...]] = {}

    def get(self, name: str) -> tuple[ContributionId, ...]:
        out = self._cache.get(name)
        if out is None:
            rows = self._rows[self._status == STATUS_CODES[name]]
            names = self._names
            out = tuple((names[c], q) for c, q in
                        zip(self._codes[rows].tolist(), self._seqs[rows].tolist(), strict=True))
            self._cache[name] = out
        return out


@dataclass(frozen=True)
class Cluster:
    """One group of mutually consistent contributions. mean (d,), cov (d, d)."""

    mean: np.ndarray
    cov: np.ndarray
    n: int
    sources: tuple[Source, ...]
    ids: tuple[ContributionId, ...]


@dataclass(frozen=True)
class ConflictReport:
    """Two consistent clusters that disagree: the belief shows clusters[0], not an average.

    distance_d2: squared Mahalanobis distance between the clusters' fusions; bound: the
    gate's chi-squared bound it exceeds.
    """

    clusters: tuple[Cluster, Cluster]
    distance_d2: float
    bound: float

    def describe(self) -> str:
        a, b = self.clusters
        return (f"two clusters disagree (d2={self.distance_d2:.1f} > {self.bound:.1f}): "
                f"{a.n} contributions from sources {list(a.sources)} at {a.mean.round(3).tolist()}"
                f" vs {b.n} from {list(b.sources)} at {b.mean.round(3).tolist()}")


class Belief:
    """The fused estimate of one key: a pure function of the set of contributions.

    mean (d,), cov (d, d), Y (d, d), y (d,): read-only arrays. `rule` names the fusion
    rule; `conflict` is set when two consistent clusters disagree; `quarantined_sources`
    lists sources whose contributions were excluded, `quarantine_evidence` says why. Ids
    are tuples (source, seq), built on first access. `==` compares the bits of every
    number and every id.
    """

    __slots__ = ("key", "dim", "mean", "cov", "Y", "y", "rule", "conflict",
                 "quarantined_sources", "time_us", "n_accepted", "n_rejected",
                 "n_conflicting", "n_quarantined", "_ids", "quarantine_evidence",
                 "equivocated_ids")

    def __init__(self, key: Hashable, mean: np.ndarray, cov: np.ndarray, Y: np.ndarray,  # noqa: N803
                 y: np.ndarray, rule: Rule, conflict: ConflictReport | None,
                 quarantined_sources: tuple[Source, ...], time_us: int,
                 counts: Sequence[int], ids: IdSource,
                 quarantine_evidence: tuple[str, ...] = (),
                 equivocated_ids: tuple[ContributionId, ...] = ()) -> None:
        self.key = key
        self.dim = int(mean.shape[0])
        self.mean, self.cov, self.Y, self.y = _frozen(mean), _frozen(cov), _frozen(Y), _frozen(y)
        self.rule: Rule = rule
        self.conflict = conflict
        self.quarantined_sources = quarantined_sources
        self.time_us = time_us
        n_acc, n_rej, n_con, n_qua = counts
        self.n_accepted, self.n_rejected = int(n_acc), int(n_rej)
        self.n_conflicting, self.n_quarantined = int(n_con), int(n_qua)
        self._ids = ids
        self.quarantine_evidence = quarantine_evidence  # one line per quarantined source
        self.equivocated_ids = equivocated_ids  # ids held with two contents: excluded

    @property
    def n_equivocated(self) -> int:
        return len(self.equivocated_ids)

    @property
    def accepted_ids(self) -> tuple[ContributionId, ...]:
        return self._ids.get("accepted")

    @property
    def rejected_ids(self) -> tuple[ContributionId, ...]:
        """Failed the chi-squared gate (outliers), counted against their source's trust."""
        return self._ids.get("rejected")

    @property
    def conflicting_ids(self) -> tuple[ContributionId, ...]:
        """In the second cluster of a conflict (not counted against trust)."""
        return self._ids.get("conflicting")

    @property
    def quarantined_ids(self) -> tuple[ContributionId, ...]:
        return self._ids.get("quarantined")

    @property
    def in_conflict(self) -> bool:
        return self.conflict is not None

    @property
    def std(self) -> np.ndarray:
        """(d,) per-axis standard deviations."""
        return np.sqrt(np.diagonal(self.cov))

    def _signature(self) -> tuple[object, ...]:
        arrays = b"".join(a.tobytes() for a in (self.mean, self.cov, self.Y, self.y))
        conflict = None
        if self.conflict is not None:
            conflict = (self.conflict.distance_d2,
                        tuple((c.mean.tobytes(), c.cov.tobytes(), c.ids)
                              for c in self.conflict.clusters))
        ids = tuple(self._ids.get(name) for name in STATUS_CODES)
        return (self.key, self.rule, arrays, conflict, self.quarantined_sources,
                self.time_us, ids, self.equivocated_ids)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Belief):
            return NotImplemented
        return self._signature() == other._signature()

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (f"Belief(key={self.key!r}, mean={self.mean.round(4).tolist()}, "
                f"std={self.std.round(4).tolist()}, n_accepted={self.n_accepted}, "
                f"n_rejected={self.n_rejected}, rule={self.rule!r}, "
                f"conflict={self.in_conflict}, quarantined={list(self.quarantined_sources)})")


@dataclass(frozen=True)
class TrustReport:
    """Per-source trust from the whole history (see trust.py for the tests).

    faulty: quarantined (its contributions are excluded from every belief, still tested).
    accepted / rejected / conflicting: its tested contributions, gated against the other
    sources; equivocated: its ids held with two contents; log10_p: the p-value of each
    test (rejections, consistency, minority, equivocation); evidence: the same in words.
    """

    source: Source
    accepted: int
    rejected: int
    conflicting: int
    invalid: int
    faulty: bool
    evidence: str
    cleared_through: int = -1
    equivocated: int = 0
    consistency_d2: float = 0.0
    consistency_dof: int = 0
    minority_keys: int = 0
    keys: int = 0
    log10_p: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    reason: str = ""  # the test that quarantined it

    @property
    def rejection_rate(self) -> float:
        judged = self.accepted + self.rejected
        return self.rejected / judged if judged else 0.0


@dataclass(frozen=True)
class LedgerStats:
    """Local counters (not replicated): what arrived and was not stored, and the gaps."""

    stored: int
    duplicates: int
    equivocations: int
    invalid: int
    invalid_by_field: Mapping[str, int] = field(default_factory=dict)
    invalid_by_source: Mapping[Source, int] = field(default_factory=dict)
    gaps: Mapping[Source, int] = field(default_factory=dict)
