"""Ledger: the exactly-once set of contributions, and the beliefs that are functions of it.

A facade over: validate.py (one atomic validation for every entry point), holdings.py
(what is held and how a batch gets in: coding.py for source and key identities,
store.py for columnar rows with content digests, ids.py for which ids are held,
keys.py for each key's rows), evaluation.py + robust.py (the source-level gate,
conflicts, evidence), trust.py (whole-history tests, quarantine) and replication.py
(summaries, exchange, merge).

Every contribution is identified by (source, seq). An id seen again with the same content
is a duplicate (counted, dropped); with other content it is an equivocation: every
version is excluded from fusion, the two smallest digests are kept (so replicas converge
on the same evidence whatever they exchange) and the source is charged. Beliefs are
computed lazily: only keys touched since the last query are evaluated again, and each
key's evaluation is cached per set of quarantined sources that touch it.

A refresh (levels.py) evaluates the touched keys at every trust level and settles who is
quarantined; each key's belief is its evaluation at the last level.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Sequence
from typing import Any

import numpy as np

from droneswarm.fusion import trust as trustlib
from droneswarm.fusion.coding import key_sort_key, source_sort_key
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.contribution import Contribution, ContributionId, Source
from droneswarm.fusion.errors import FusionError, InvalidContributionError
from droneswarm.fusion.evaluation import KeyEval
from droneswarm.fusion.holdings import ACC, DUP, EQV, INV, LOW, SHIFT, Holdings
from droneswarm.fusion.keys import KeyRows
from droneswarm.fusion.levels import Levels
from droneswarm.fusion.replication import held_rows, missing_from, summarize
from droneswarm.fusion.results import (
    AddManyResult,
    AddResult,
    AddStatus,
    Belief,
    LedgerStats,
    TrustReport,
)
from droneswarm.fusion.summary import LedgerSummary
from droneswarm.fusion.validate import Checked, check_columns, check_now, check_objects


class NoEstimateError(FusionError, KeyError):
    """A key has no belief: unknown, or every contribution was rejected or excluded."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "no estimate"


class Ledger:
    """Exactly-once set of contributions with lazily computed, order-independent beliefs."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config if config is not None else FusionConfig()
        self._h = Holdings()
        self._cleared: dict[Source, int] = {}
        self._clearance_changed = False
        self._levels = Levels(self._h, self.config)
        self._beliefs_cache: dict[Hashable, Belief] | None = None
        self._generation = 0
        self._evidence: dict[int, str] = {}
        self._evidence_gen = -1
        self._invalid_by_field: dict[str, int] = {}
        self._invalid_by_source: dict[Source, int] = {}

    # ----------------------------------------------------------------- adding
    def add(self, c: Contribution, now_us: int | None = None) -> AddResult:
        """Add one contribution. now_us (same clock as time_us) enables the future check."""
        cid = (c.source, c.seq) if isinstance(c, Contribution) else (None, None)
        codes, errors = self._ingest(check_objects([c], check_now(now_us), self.config,
                                                   self._h.dim_of, self._h.records))
        return AddResult(_STATUS[int(codes[0])], cid, errors.get(0))

    def add_many(self, cs: Iterable[Contribution], now_us: int | None = None) -> AddManyResult:
        """Add a batch (validated and converted together: much faster than add per item)."""
        items = list(cs)
        codes, errors = self._ingest(check_objects(items, check_now(now_us), self.config,
                                                   self._h.dim_of, self._h.records))

        def id_of(i: int) -> tuple[object, int]:
            return (items[i].source, int(items[i].seq))  # type: ignore[attr-defined]

        return _summarise(codes, errors, id_of)

    def add_arrays(
        self, sources: Sequence[Source] | Source | np.ndarray, seqs: Any, times_us: Any,
        keys: Any, means: Any, covs: Any, now_us: int | None = None,
    ) -> AddManyResult:
        """Columnar batch of mean + covariance contributions, all of one dimension d.

        sources: one source, an int array (n,) or a list of n; seqs, times_us: (n,) ints
        (a time may be one int); keys: one key or a list of n; means (n, d); covs (n, d, d).
        Shapes that do not match raise InvalidContributionError before anything is stored;
        bad rows are refused one by one, the others stored.
        """
        checked = check_columns(sources, seqs, times_us, keys, means, covs,
                                check_now(now_us), self.config, self._h.dim_of)
        codes, errors = self._ingest(checked)
        where: dict[int, tuple[object, int]] = {}
        if (codes == EQV).any():
            for b in checked.batches:
                for j, i in enumerate(b.pos.tolist()):
                    where[i] = (b.sources[j] if isinstance(b.sources, list)
                                else int(b.sources[j]), int(b.seq[j]))
        return _summarise(codes, errors, where.__getitem__)

    def _count_invalid(self, e: InvalidContributionError) -> None:
        self._invalid_by_field[e.field] = self._invalid_by_field.get(e.field, 0) + 1
        src = e.source if isinstance(e.source, int | str) else repr(e.source)
        self._invalid_by_source[src] = self._invalid_by_source.get(src, 0) + 1

    def _ingest(self, checked: Checked,
                ) -> tuple[np.ndarray, dict[int, InvalidContributionError]]:
        """Store the checked batches: a status code per input item (ACC, DUP, EQV, INV)
        and the error of each invalid one, by position."""
        codes = np.zeros(checked.n, dtype=np.int8)
        errors: dict[int, InvalidContributionError] = {}
        for i, e in checked.errors:
            self._count_invalid(e)
            codes[i] = INV
            errors[i] = e
        for b in checked.batches:
            codes[b.pos] = self._h.insert(b)
        return codes, errors

    # ----------------------------------------------------------------- evaluation
    def _refresh(self) -> None:
        self._h.flush()
        if not self._h.dirty and not self._clearance_changed:
            return
        self._levels.refresh(self._cleared, self._clearance_changed)
        self._clearance_changed = False
        self._beliefs_cache = None
        self._generation += 1  # trust evidence may have changed: beliefs are rebuilt

    @property
    def _quarantined(self) -> frozenset[int]:
        return self._levels.quarantined

    @property
    def _tests(self) -> list[trustlib.SourceTests]:
        return self._levels.tests

    def _final(self, ks: KeyRows) -> KeyEval:
        return self._levels.final(ks, self._cleared)

    def _belief_of(self, ks: KeyRows) -> Belief | None:
        ev = self._final(ks)
        if ev.generation == self._generation:
            return ev.cached
        names = self._h.src.names
        qs = sorted(ev.excluded, key=lambda c: int(self._h.src.rank[c]))
        q_names = tuple(names[c] for c in qs)
        q_ev = tuple(self._evidence_of(c) for c in qs)
        store = self._h.stores[ks.d]
        eq: tuple[tuple[Source, int], ...] = ()
        if ev.n_equivocated:
            eq = tuple(dict.fromkeys(sorted(
                ((names[int(store.src[r])], int(store.seq[r]))
                 for r in ks.equivocated_rows(store).tolist()),
                key=lambda t: (source_sort_key(t[0]), t[1]))))
        ev.cached = ev.belief(store, names, q_names, q_ev, eq)
        ev.generation = self._generation
        return ev.cached

    def _evidence_of(self, code: int) -> str:
        """The quarantine evidence of a source, once per refresh."""
        if self._evidence_gen != self._generation:
            self._evidence, self._evidence_gen = {}, self._generation
        text = self._evidence.get(code)
        if text is None:
            text = self._evidence[code] = trustlib.evidence_text(self._tests[code], True,
                                                                 self.config)
        return text

    # ----------------------------------------------------------------- queries
    def keys(self) -> list[Hashable]:
        """Every key with at least one stored contribution, in canonical order."""
        if self._h.sorted_keys is None:
            self._h.sorted_keys = sorted(self._h.keys, key=key_sort_key)
        return list(self._h.sorted_keys)

    def belief(self, key: Hashable) -> Belief:
        """The belief of one key. Raises NoEstimateError if there is none."""
        self._refresh()
        ks = self._h.keys.get(key)
        if ks is None:
            raise NoEstimateError(f"no contribution for key {key!r}")
        belief = self._belief_of(ks)
        if belief is None:
            ev = self._final(ks)
            note = ev.note if ev.idx.size else "every contribution is equivocated (excluded)"
            raise NoEstimateError(f"key {key!r} has no estimate: {note}")
        return belief

    def beliefs(self) -> dict[Hashable, Belief]:
        """Every key that has an estimate, in canonical key order (cached)."""
        self._refresh()
        if self._beliefs_cache is None:
            out = {}
            for key in self.keys():
                b = self._belief_of(self._h.keys[key])
                if b is not None:
                    out[key] = b
            self._beliefs_cache = out
        return dict(self._beliefs_cache)

    def trust(self) -> dict[Source, TrustReport]:
        """Per source, in canonical order: the whole-history tests, the quarantine flag
        and the evidence with its numbers."""
        self._refresh()
        out: dict[Source, TrustReport] = {}
        q = self._quarantined
        for c, name in sorted(enumerate(self._h.src.names), key=lambda t: source_sort_key(t[1])):
            t = self._tests[c]
            faulty = c in q
            out[name] = TrustReport(
                name, t.accepted, t.rejected, t.conflicting,
                self._invalid_by_source.get(name, 0), faulty,
                trustlib.evidence_text(t, faulty, self.config), self._cleared.get(name, -1),
                t.equivocated, t.consistency_d2, t.consistency_dof, t.minority_keys,
                t.keys_present, t.log10_p, t.worst[1] if faulty else "")
        for name, n_bad in self._invalid_by_source.items():
            if name not in out and isinstance(name, int | str):
                out[name] = TrustReport(name, 0, 0, 0, n_bad, False,
                                        f"{n_bad} invalid contributions, none stored")
        return out

    def quarantined_sources(self) -> list[Source]:
        self._refresh()
        return sorted((self._h.src.names[c] for c in self._quarantined), key=source_sort_key)

    def clear_quarantine(self, source: Source) -> None:
        """Forgive a source: evidence up to its highest seq held so far no longer counts."""
        code = self._h.src.code_of.get(source)
        if code is None:
            raise FusionError(f"unknown source {source!r}")
        top = -1
        for st in self._h.stores.values():
            m = st.held[: st.n] & (st.src[: st.n] == code)
            if m.any():
                top = max(top, int(st.seq[: st.n][m].max()))
        self._set_cleared(source, top)

    def _set_cleared(self, source: Source, through: int) -> None:
        if through > self._cleared.get(source, -1):
            self._cleared[source] = through
            self._clearance_changed = True
            self._beliefs_cache = None

    # ----------------------------------------------------------------- replication
    def summary(self) -> LedgerSummary:
        """Per source: the seqs held and their content digests; plus the clearances."""
        return summarize(held_rows(self._h.stores), self._h.src.names, self._cleared)

    def missing_from(self, summary: LedgerSummary) -> list[Contribution]:
        """Every version this ledger holds that `summary` says the other lacks (an id it
        does not hold, or another content of one it holds)."""
        return missing_from(held_rows(self._h.stores), self._h.stores, self._h.src.names,
                            [ks.key for ks in self._h.key_list], summary)

    def update_from(self, other: Ledger) -> AddManyResult:
        """In place: add what `other` holds and this ledger lacks, and its clearances."""
        res = self.add_many(other.missing_from(self.summary()))
        for s, v in other._cleared.items():
            self._set_cleared(s, v)
        return res

    def merge(self, other: Ledger) -> Ledger:
        """A new ledger holding the union (commutative, associative, idempotent)."""
        out = self.copy()
        out.update_from(other)
        return out

    def copy(self) -> Ledger:
        """An independent ledger holding the same set and clearances (not the counters)."""
        out = Ledger(self.config)
        out.add_many(self.missing_from(LedgerSummary()))
        for s, v in self._cleared.items():
            out._set_cleared(s, v)
        return out

    @property
    def stats(self) -> LedgerStats:
        gaps = {s: v.n_missing for s, v in self.summary().sources.items()}
        return LedgerStats(len(self._h.where), self._h.n_duplicates, self._h.n_equivocations,
                           sum(self._invalid_by_field.values()), dict(self._invalid_by_field),
                           dict(self._invalid_by_source), gaps)

    def equivocated_ids(self) -> list[ContributionId]:
        """Every id held with two contents (all versions excluded), in canonical order."""
        names = self._h.src.names
        out = [(names[cid >> SHIFT], cid & LOW) for cid in self._h.versions]
        return sorted(out, key=lambda t: (source_sort_key(t[0]), t[1]))

    def __len__(self) -> int:
        return len(self._h.where)


_STATUS: tuple[AddStatus, ...] = ("accepted", "duplicate", "equivocation", "invalid")


def _summarise(codes: np.ndarray, errors: dict[int, InvalidContributionError],
               id_of: Any) -> AddManyResult:
    n = np.bincount(codes, minlength=4)
    eq = np.flatnonzero(codes == EQV).tolist()
    return AddManyResult(int(n[ACC]), int(n[DUP]), int(n[INV]),
                         tuple(errors[i] for i in sorted(errors)), int(n[EQV]),
                         tuple(id_of(i) for i in eq))
