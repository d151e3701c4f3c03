"""Ledger: the exactly-once set of contributions, and the beliefs that are functions of it.

Every contribution is identified by (source, seq). The ledger stores each id once
(duplicates are counted and dropped; the same id with different content keeps the
canonical one, smallest bits), validates in batches (invalid input is counted, named and
never stored), and computes beliefs lazily: keys touched since the last query are gated
and fused again, everything else comes from the cache. Beliefs, trust and conflict
reports depend only on the set held plus the replicated quarantine clearances, so two
replicas that hold the same set agree bit for bit, whatever the arrival order, the
duplicates or the grouping of merges.

Refresh, in order (see gating.py for the gate):
 1. gate every touched key with all sources (round 0) -> per-row accepted / rejected /
    conflicting; this is the trust evidence;
 2. quarantine every source that, on some prefix of its seqs after its last clearance,
    had >= quarantine_min_count rejections at a rate >= quarantine_rejection_rate;
 3. gate again, without the quarantined sources, every key they contributed to
    (starting from round 0's accepted rows);
 4. fuse the accepted rows (information sum), then fold in correlated contributions by
    covariance intersection.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass
from itertools import repeat
from typing import Any

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.ci import covariance_intersection
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.conflict import find_conflicts
from droneswarm.fusion.contribution import (
    SEQ_LIMIT,
    Contribution,
    Source,
    canonicalize,
    canonicalize_arrays,
    check_header,
)
from droneswarm.fusion.errors import FusionError, InvalidContributionError
from droneswarm.fusion.gating import Rows, chi2_bound, fused, gate
from droneswarm.fusion.ids import IdIndex
from droneswarm.fusion.results import (
    AddManyResult,
    AddResult,
    AddStatus,
    Belief,
    Cluster,
    ConflictReport,
    IdSource,
    LedgerStats,
    Rule,
    TrustReport,
)
from droneswarm.fusion.store import (
    ACCEPTED,
    PENDING,
    QUARANTINED,
    REJECTED,
    Store,
)
from droneswarm.fusion.summary import LedgerSummary, SourceSummary
from droneswarm.fusion.trust import quarantine, trust_counts

SHIFT = 40  # composite id = source code << 40 | seq; a row location = dim << 40 | row
LOW = (1 << SHIFT) - 1
INT_LUT = 1 << 16  # int sources below this are coded through a table


_Outcome = tuple[AddStatus, tuple[object, object], InvalidContributionError | None, bool]


class NoEstimateError(FusionError, KeyError):
    """A key has no belief: unknown, or every contribution was rejected or excluded."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "no estimate"


@dataclass
class _KeyState:
    key: Hashable
    code: int
    d: int
    final_q: frozenset[int] = frozenset()  # quarantined sources the cached belief excluded
    belief: Belief | None = None
    make: _Evaluation | None = None  # builds the belief on first access after an evaluation
    seg: int = 0  # this key's segment in `make`
    note: str = "not evaluated yet"

    def get(self) -> Belief | None:
        if self.make is not None:
            self.belief = self.make(self.seg, self.key, self.final_q)
            self.make = None
        return self.belief


class Ledger:
    """Exactly-once set of contributions with lazily computed, order-independent beliefs."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config if config is not None else FusionConfig()
        self._src_code: dict[Source, int] = {}
        self._src_names: list[Source] = []
        self._int_lut = np.full(0, -1, dtype=np.int64)  # int source id -> code (-1: none)
        self._rank = np.zeros(0, dtype=np.int64)
        self._stores: dict[int, Store] = {}
        self._keys: dict[Hashable, _KeyState] = {}
        self._key_code: dict[Hashable, int] = {}
        self._key_dim = np.zeros(16, dtype=np.int64)  # per key code
        self._key_list: list[_KeyState] = []
        self._key_src = np.zeros((16, 16), dtype=bool)  # key code x source code
        self._where = IdIndex()  # composite id -> dim << 40 | row
        self._cleared: dict[Source, int] = {}
        self._quarantined: frozenset[int] = frozenset()
        self._trust_evidence: dict[int, str] = {}
        self._dirty = np.zeros(16, dtype=bool)  # per key code: touched since last refresh
        self._any_dirty = False
        self._converged0 = np.zeros(16, dtype=bool)  # per key: round 0's gate converged
        self._gathered: tuple[Any, Any] | None = None  # last evaluation's canonical rows
        self._sums0: tuple[Any, Any] | None = None  # round 0's sums of those rows
        self._clearance_changed = False
        self._keys_with_q: set[int] = set()
        self._beliefs_cache: dict[Hashable, Belief] | None = None
        self._n_duplicates = 0
        self._last_dups = 0  # rows of the last _insert that were not fresh
        self._n_replaced = 0
        self._invalid_by_field: dict[str, int] = {}
        self._invalid_by_source: dict[Source, int] = {}

    # ----------------------------------------------------------------- identities
    def _code(self, source: Source) -> int:
        code = self._src_code.get(source)
        if code is None:
            code = len(self._src_names)
            self._src_code[source] = code
            self._src_names.append(source)
            order = sorted(range(len(self._src_names)),
                           key=lambda c: _source_sort_key(self._src_names[c]))
            rank = np.empty(len(order), dtype=np.int64)
            rank[order] = np.arange(len(order))
            self._rank = rank
        return code

    def _int_codes(self, values: np.ndarray) -> np.ndarray:
        """Source codes of int sources (m,): a table lookup for small non-negative ids
        (drone system ids, 0..65535), a sort otherwise."""
        if values.size == 0:
            return np.zeros(0, dtype=np.int64)
        lo, hi = int(values.min()), int(values.max())
        if lo < 0 or hi >= INT_LUT:
            uniq, inv = np.unique(values, return_inverse=True)
            table = np.array([self._code(int(u)) for u in uniq.tolist()], dtype=np.int64)
            return table[inv.reshape(-1)]
        if self._int_lut.size <= hi:
            grown = np.full(max(hi + 1, 2 * self._int_lut.size), -1, dtype=np.int64)
            grown[: self._int_lut.size] = self._int_lut
            self._int_lut = grown
        codes = self._int_lut[values]
        if (codes < 0).any():
            for v in np.unique(values[codes < 0]).tolist():
                self._int_lut[v] = self._code(v)
            codes = self._int_lut[values]
        return codes

    def _codes(self, sources: list[Source]) -> np.ndarray:
        if len(sources) == 1:
            return np.array([self._code(sources[0])], dtype=np.int64)
        if sources and all(type(s) is int for s in sources[:1]):
            try:
                arr = np.asarray(sources, dtype=np.int64)
            except (TypeError, ValueError, OverflowError):
                arr = None
            if arr is not None and arr.ndim == 1 and all(type(s) is int for s in sources):
                return self._int_codes(arr)
        return np.array([self._code(s) for s in sources], dtype=np.int64)

    def _key_codes(self, keys: list[Hashable], d: int, ok: np.ndarray) -> tuple[np.ndarray,
                                                                               list[int]]:
        """(n,) codes of the keys of rows where ok (-1 elsewhere), creating new keys with
        dimension d; and the rows whose key already has another dimension."""
        n = len(keys)
        try:  # one C-level pass over the keys (the common case: all are known)
            found = np.fromiter(map(self._key_code.get, keys, repeat(-1)), dtype=np.int64,
                                count=n)
        except TypeError:  # an unhashable key: only the rows where ok must be hashable
            found = np.full(n, -1, dtype=np.int64)
            for i in np.flatnonzero(ok).tolist():
                found[i] = self._key_code.get(keys[i], -1)
        new = np.flatnonzero(ok & (found < 0))
        if new.size:
            for i in new.tolist():
                k = keys[i]
                code = self._key_code.get(k)
                if code is None:
                    code = self._new_key(k, d)
                found[i] = code
        out = np.where(ok, found, -1)
        wrong = np.flatnonzero(ok & (self._key_dim[np.maximum(out, 0)] != d))
        out[wrong] = -1
        return out, wrong.tolist()

    def _new_key(self, key: Hashable, d: int) -> int:
        ks = _KeyState(key, len(self._key_list), d)
        self._keys[key] = ks
        self._key_code[key] = ks.code
        self._key_list.append(ks)
        if ks.code >= self._key_dim.size:
            grown = np.zeros(2 * self._key_dim.size, dtype=np.int64)
            grown[: self._key_dim.size] = self._key_dim
            self._key_dim = grown
        self._key_dim[ks.code] = d
        return ks.code

    def _store(self, d: int) -> Store:
        st = self._stores.get(d)
        if st is None:
            st = self._stores[d] = Store(d)
        return st

    # ----------------------------------------------------------------- adding
    def add(self, c: Contribution, now_us: int | None = None) -> AddResult:
        """Add one contribution. now_us (same clock as time_us) enables the future check."""
        status, cid, err, replaced = self._ingest([c], now_us)[0]
        return AddResult(status, cid, err, replaced)

    def add_many(self, cs: Iterable[Contribution], now_us: int | None = None) -> AddManyResult:
        """Add a batch (validated and converted together: much faster than add per item)."""
        results = self._ingest(list(cs), now_us)
        errors = tuple(r[2] for r in results if r[2] is not None)
        return AddManyResult(sum(1 for r in results if r[0] == "accepted"),
                             sum(1 for r in results if r[0] == "duplicate"), len(errors), errors)

    def add_arrays(
        self, sources: Sequence[Source] | Source, seqs: Any, times_us: Any, keys: Any,
        means: Any, covs: Any, now_us: int | None = None,
    ) -> AddManyResult:
        """Columnar batch of mean + covariance contributions, all of one dimension d.

        sources: one source or (n,); seqs, times_us: (n,) ints (or one time); keys: one
        key or a list of n; means: (n, d); covs: (n, d, d).
        """
        seq = np.asarray(seqs, dtype=np.int64)
        n = int(seq.shape[0])
        t_us = np.broadcast_to(np.asarray(times_us, dtype=np.int64), (n,))
        vec = np.asarray(means, dtype=float)
        mat = np.asarray(covs, dtype=float)
        if vec.ndim != 2 or vec.shape[0] != n or mat.shape != (n, vec.shape[1], vec.shape[1]):
            raise InvalidContributionError(
                "covs", f"must have shape (n, d, d) matching means (n, d); got means "
                f"{vec.shape}, covs {mat.shape}, seqs ({n},)")
        d = int(vec.shape[1])
        src_arr: np.ndarray | None = None
        if isinstance(sources, np.ndarray) and sources.dtype.kind in "iu":
            src_arr = np.broadcast_to(sources.astype(np.int64), (n,))
            src_list: Any = _LazyList(src_arr)
        elif isinstance(sources, int | str | np.integer):
            one = int(sources) if isinstance(sources, np.integer) else sources
            src_list = [one] * n
        else:
            src_list = [int(s) if isinstance(s, np.integer) else s for s in sources]
        key_list = list(keys) if isinstance(keys, list) else [keys] * n
        if len(src_list) != n or len(key_list) != n:
            raise InvalidContributionError("sources", f"sources and keys need {n} entries")

        def describe(i: int) -> tuple[object, object, object]:
            return src_list[i], int(seq[i]), key_list[i]

        canon = canonicalize_arrays(vec, mat, np.ones(n, dtype=bool), self.config,
                                    describe=describe)
        errors: list[InvalidContributionError] = [e for _i, e in canon.bad]
        ok = canon.ok.copy()
        bad_seq = (seq < 0) | (seq >= SEQ_LIMIT)
        future = (t_us > now_us + self.config.max_future_us if now_us is not None
                  else np.zeros(n, dtype=bool))
        for i in np.flatnonzero(ok & (bad_seq | future)).tolist():
            if bad_seq[i]:
                errors.append(InvalidContributionError("seq", "must be an int in [0, 2^40)",
                                                       *describe(i)))
            else:
                errors.append(InvalidContributionError(
                    "time_us", f"is {int(t_us[i]) - int(now_us or 0)} us in the future "
                    f"(limit {self.config.max_future_us} us)", *describe(i)))
        ok &= ~(bad_seq | future)
        try:
            kcodes, wrong = self._key_codes(key_list, d, ok)
        except TypeError as exc:
            raise InvalidContributionError("keys", f"must all be hashable ({exc})") from exc
        for i in wrong:
            ok[i] = False
            errors.append(InvalidContributionError(
                "mean", f"has dimension {d} but key {key_list[i]!r} has dimension "
                f"{self._keys[key_list[i]].d}", *describe(i)))
        for e in errors:
            self._count_invalid(e)
        idx = np.flatnonzero(ok)
        if src_arr is not None:
            codes = self._int_codes(src_arr if idx.size == n else src_arr[idx])
        else:
            codes = self._codes([src_list[i] for i in idx.tolist()])
        rec = canon.rec if canon.rec is not None else self._store(d).records(canon.yp, canon.yv)
        sel = slice(None) if idx.size == n else idx  # a view when every row is good
        status = self._insert(d, codes, seq[sel], t_us[sel], kcodes[sel],
                              np.zeros(idx.size, dtype=bool), rec[sel], canon.rec is not None)
        dups = sum(1 for s in status if s[0] == "duplicate") if self._last_dups else 0
        return AddManyResult(len(status) - dups, dups, len(errors), tuple(errors))

    def _count_invalid(self, e: InvalidContributionError) -> None:
        self._invalid_by_field[e.field] = self._invalid_by_field.get(e.field, 0) + 1
        src = e.source if isinstance(e.source, int | str) else repr(e.source)
        self._invalid_by_source[src] = self._invalid_by_source.get(src, 0) + 1

    def _ingest(self, cs: list[Contribution], now_us: int | None) -> list[_Outcome]:
        """(status, id, error, replaced) per contribution, in order."""
        results: list[_Outcome | None] = [None] * len(cs)
        groups: dict[int, list[int]] = {}
        dims: dict[Hashable, int] = {}  # a new key takes its first good contribution's d
        keys = self._keys
        for i, c in enumerate(cs):
            if type(c) is not Contribution and not isinstance(c, Contribution):
                err = InvalidContributionError("contribution", f"is a {type(c).__name__}")
                self._count_invalid(err)
                results[i] = ("invalid", (None, None), err, False)
                continue
            try:
                ks = keys.get(c.key)
                dim = ks.d if ks is not None else dims.get(c.key)
            except TypeError:  # unhashable: check_header names it
                dim = None
            err = check_header(c, self.config, now_us, dim)
            if err is not None:
                self._count_invalid(err)
                results[i] = ("invalid", c.id, err, False)
                continue
            d = c.dim
            if dim is None:
                dims[c.key] = d
            members = groups.get(d)
            if members is None:
                members = groups[d] = []
            members.append(i)
        for d, members in groups.items():
            batch = [cs[i] for i in members]
            canon = canonicalize(batch, d, self.config)
            for j, err in canon.bad:
                self._count_invalid(err)
                results[members[j]] = ("invalid", batch[j].id, err, False)
            good = np.flatnonzero(canon.ok)
            if good.size == 0:
                continue
            goods = batch if good.size == len(batch) else [batch[j] for j in good.tolist()]
            kcodes, _wrong = self._key_codes([c.key for c in goods], d,
                                             np.ones(len(goods), dtype=bool))
            rec = canon.rec if canon.rec is not None else self._store(d).records(canon.yp,
                                                                                 canon.yv)
            status = self._insert(
                d, self._codes([c.source for c in goods]),
                np.array([c.seq for c in goods], dtype=np.int64),
                np.array([c.time_us for c in goods], dtype=np.int64), kcodes,
                np.array([c.correlated for c in goods], dtype=bool),
                rec if good.size == len(batch) else rec[good], canon.rec is not None)
            for j, st in zip(good.tolist(), status, strict=True):
                results[members[j]] = (st[0], (batch[j].source, batch[j].seq), None, st[1])
        return [r if r is not None else ("invalid", (None, None), None, False)
                for r in results]

    def _insert(self, d: int, codes: np.ndarray, seq: np.ndarray, t_us: np.ndarray,
                kcodes: np.ndarray, corr: np.ndarray, rec: np.ndarray, derived: bool,
                ) -> list[tuple[AddStatus, bool]]:
        """Store valid canonical rows, dedup by composite id. Returns (status, replaced).

        rec (m, width): the rows' store records (Store.records; `derived`: complete)."""
        m = int(seq.shape[0])
        if m == 0:
            return []
        comp = (codes << SHIFT) | seq
        if m == 1:
            first = np.ones(1, dtype=bool)
        else:
            _u, first_idx = np.unique(comp, return_index=True)
            first = np.zeros(m, dtype=bool)
            first[first_idx] = True
        loc = self._where.lookup(comp)
        fresh = first & (loc < 0)
        status: list[tuple[AddStatus, bool]] = [("accepted", False)] * m
        for j in np.flatnonzero(~fresh).tolist():
            replaced = bool(loc[j] >= 0) and self._maybe_replace(
                int(comp[j]), int(loc[j]), d, codes[j], seq[j], t_us[j], kcodes[j], corr[j],
                rec[j], derived)
            status[j] = ("accepted", True) if replaced else ("duplicate", False)
            self._n_duplicates += 0 if replaced else 1
        self._last_dups = int(m - fresh.sum())
        if self._last_dups < m:
            sel = slice(None) if self._last_dups == 0 else np.flatnonzero(fresh)  # no copy
            rows = self._append(d, codes[sel], seq[sel], t_us[sel], kcodes[sel], corr[sel],
                                rec[sel], derived)
            self._where.add(comp[sel], (d << SHIFT) | rows)
        return status

    def _append(self, d: int, codes: np.ndarray, seq: np.ndarray, t_us: np.ndarray,
                kcodes: np.ndarray, corr: np.ndarray, rec: np.ndarray, derived: bool,
                ) -> np.ndarray:
        rows = self._store(d).append(codes, seq, t_us, kcodes, corr, rec, derived)
        nk, ns = len(self._key_list), len(self._src_names)
        if nk > self._key_src.shape[0] or ns > self._key_src.shape[1]:
            grown = np.zeros((max(nk, 2 * self._key_src.shape[0]),
                              max(ns, 2 * self._key_src.shape[1])), dtype=bool)
            grown[: self._key_src.shape[0], : self._key_src.shape[1]] = self._key_src
            self._key_src = grown
            dirty = np.zeros(grown.shape[0], dtype=bool)
            dirty[: self._dirty.size] = self._dirty
            self._dirty = dirty
        self._key_src[kcodes, codes] = True
        self._dirty[kcodes] = True
        self._any_dirty = True
        self._beliefs_cache = None
        return rows

    def _maybe_replace(self, cid: int, where: int, d: int, code: int, seq: int, t_us: int,
                       kcode: int, corr: bool, rec: np.ndarray, derived: bool) -> bool:
        """Same id seen again: keep whichever content has the smaller bits (order-free).

        rec (width,): the new content's store record."""
        old_d, row = where >> SHIFT, where & LOW
        if old_d != d:
            return False
        store = self._stores[d]
        new = Store.content_of(rec[: store.k + d], t_us, corr)
        old = store.content(row)
        old_key = self._key_list[int(store.keyc[row])].key
        key = self._key_list[int(kcode)].key
        if new == old and key == old_key:
            return False
        self._n_replaced += 1
        if (new, repr(key)) >= (old, repr(old_key)):
            return False
        store.live[row] = False
        self._dirty[int(store.keyc[row])] = True
        rows = self._append(d, np.array([code]), np.array([seq]), np.array([t_us]),
                            np.array([kcode]), np.array([corr]), rec[None, :], derived)
        self._where.set(cid, (d << SHIFT) | int(rows[0]))
        return True

    # ----------------------------------------------------------------- evaluation
    def _evaluate(self, d: int, codes: list[int], exclude: frozenset[int], final: bool,
                  ) -> None:
        """Gate and fuse keys `codes` of dimension d without the sources `exclude`."""
        from droneswarm.fusion import kernels  # numba: imported on first use

        store = self._stores[d]
        store.derive()
        key = (d, tuple(codes))
        if self._gathered is not None and self._gathered[0] == key:
            idx, src, seg, seg_codes, nseg, starts, ends, rows = self._gathered[1]
        else:
            n = store.n
            lut = np.zeros(len(self._key_list), dtype=bool)
            lut[codes] = True
            idx, seg, seg_codes, starts, ends = kernels.canonical_order(
                store.live[:n], store.keyc[:n], store.src[:n], store.seq[:n], self._rank, lut)
            src = store.src[idx]
            nseg = int(seg_codes.size)
            rows = Rows(seg, nseg, self._rank[src], idx, store.rec, store.k, d)
            self._gathered = (key, (idx, src, seg, seg_codes, nseg, starts, ends, rows))
        corr = store.corr[idx]
        excluded = (np.isin(src, np.fromiter(exclude, dtype=np.int64)) if exclude
                    else np.zeros(idx.size, dtype=bool))
        eligible = ~corr & ~excluded
        start = skip = None
        if final:
            # Round 1 starts from round 0's accepted rows; where none of them is excluded
            # and round 0 converged, the gate would find the same subset: reuse it.
            start = store.status0[idx] == ACCEPTED
            hit = np.bincount(seg, weights=start & excluded, minlength=nseg) > 0
            skip = self._converged0[seg_codes] & ~hit
        prior = None
        if final and self._sums0 is not None and self._sums0[0] == key:
            prior = self._sums0[1]  # round 0's sums are the sums of `start` (accepted)
        active, sums, converged = gate(rows, eligible, d, self.config, start, skip, prior)
        if not final:
            if self._converged0.size < self._dirty.size:
                grown = np.zeros(self._dirty.size, dtype=bool)
                grown[: self._converged0.size] = self._converged0
                self._converged0 = grown
            self._converged0[seg_codes] = converged
        status = np.where(active, ACCEPTED, REJECTED).astype(np.int8)
        status[excluded] = QUARANTINED
        status[corr & ~excluded] = PENDING
        def cluster(x: np.ndarray, p: np.ndarray, pos: np.ndarray) -> Cluster:
            return self._cluster(x, p, idx[pos], src[pos], d)

        conflicts = find_conflicts(rows, eligible & ~active, active, sums, status, starts, ends,
                                   d, self.config, cluster)
        if not final:
            store.status0[idx] = status
            self._sums0 = (key, sums)
        store.status[idx] = status
        p_all, x_all, ok_all = fused(sums[0], sums[1])
        means, covs = _readonly(x_all.T), _readonly(symops.unpack(p_all))
        y_mats, y_vecs = _readonly(symops.unpack(sums[0])), _readonly(sums[1].T)
        have = ok_all & (sums[2] > 0)
        counts, t_max = kernels.segment_stats(seg, status, idx, store.time_us, nseg, ACCEPTED)
        q_of: list[frozenset[int]] | None = None
        if final and exclude:
            qa = np.array(sorted(exclude), dtype=np.int64)
            q_of = _row_sets(self._key_src[seg_codes][:, qa], qa)
        ev = _Evaluation(means, covs, y_mats, y_vecs, conflicts, counts, t_max, store, idx,
                         status, starts, ends, self._src_names, "information-sum",
                         self._trust_evidence)
        seg_l = seg_codes.tolist()
        key_list = self._key_list
        empty: frozenset[int] = frozenset()
        for s, kc in enumerate(seg_l):
            ks = key_list[kc]
            ks.final_q = q_of[s] if q_of is not None else empty
            ks.belief = None
            ks.make = ev
            ks.seg = s
        self._keys_with_q.difference_update(seg_l)
        if q_of is not None:
            self._keys_with_q.update(kc for kc, q in zip(seg_l, q_of, strict=True) if q)
        # Keys with correlated contributions (fused now, by CI) or without an estimate.
        special = np.flatnonzero((counts[:, PENDING] > 0) | ~have).tolist()
        for s in special:
            ks = key_list[seg_l[s]]
            a, b = int(starts[s]), int(ends[s])
            ks.make = None
            if counts[s, PENDING]:
                est = (means[s].copy(), covs[s].copy(), y_mats[s], y_vecs[s])
                ks.belief = self._make_belief_ci(ks, store, idx[a:b], status[a:b].copy(), est,
                                                 bool(have[s]), ks.final_q, conflicts.get(s),
                                                 int(t_max[s]))
            else:
                ks.note = ("every contribution is quarantined"
                           if counts[s, QUARANTINED] == b - a
                           else "no contribution passed the gate")

    def _cluster(self, x: np.ndarray, p: np.ndarray, rows: np.ndarray, src: np.ndarray,
                 d: int) -> Cluster:
        store = self._stores[d]
        srcs = tuple(sorted({self._src_names[c] for c in src.tolist()}, key=_source_sort_key))
        ids = tuple((self._src_names[c], q) for c, q in
                    zip(store.src[rows].tolist(), store.seq[rows].tolist(), strict=True))
        return Cluster(np.array(x), symops.unpack(p[:, None])[0], int(rows.size), srcs, ids)

    def _make_belief_ci(self, ks: _KeyState, store: Store, rows: np.ndarray,
                        status: np.ndarray, est: tuple[np.ndarray, np.ndarray, np.ndarray,
                                                       np.ndarray],
                        have: bool, q: frozenset[int], conflict: ConflictReport | None,
                        t_max: int) -> Belief | None:
        """A key with correlated contributions: gate each against the running estimate and
        fuse it by covariance intersection, in canonical order."""
        mean, cov, y_mat, y_vec = est
        rule: Rule = "information-sum"
        bound = chi2_bound(self.config.gate_confidence, ks.d)
        for j in np.flatnonzero(status == PENDING).tolist():
            r = int(rows[j])
            xc = store.xv[:, r].copy()
            pc = symops.unpack(store.pp[:, r: r + 1])[0]
            ok = True
            if not have:
                mean, cov, have = xc, pc, True
            else:
                diff = xc - mean
                ok = float(diff @ np.linalg.solve(cov + pc, diff)) <= bound
                if ok:
                    res = covariance_intersection([(mean, cov), (xc, pc)],
                                                  criterion=self.config.ci_criterion)
                    mean, cov = res.mean, res.cov
            status[j] = ACCEPTED if ok else REJECTED
            if ok:
                rule = "covariance-intersection"
                t_max = max(t_max, int(store.time_us[r]))
        store.status[rows] = status
        if rule == "covariance-intersection":
            y_mat = np.linalg.inv(cov)
            y_mat = (y_mat + y_mat.T) / 2.0
            y_vec = y_mat @ mean
        if not have:
            ks.note = "no contribution passed the gate"
            return None
        counts = np.bincount(status, minlength=5)[None, :]
        one = (_readonly(mean[None]), _readonly(cov[None]), _readonly(y_mat[None]),
               _readonly(y_vec[None]))
        ev = _Evaluation(*one, {} if conflict is None else {0: conflict}, counts,
                         np.array([t_max]), store, rows, status, np.zeros(1, dtype=np.int64),
                         np.array([len(rows)]), self._src_names, rule, self._trust_evidence)
        return ev(0, ks.key, q)

    def _refresh(self) -> None:
        if not self._any_dirty and not self._clearance_changed:
            return
        by_dim: dict[int, list[int]] = {}
        for kc in np.flatnonzero(self._dirty).tolist():
            by_dim.setdefault(self._key_list[kc].d, []).append(kc)
        for d, codes in by_dim.items():
            self._evaluate(d, codes, frozenset(), final=False)
        q = self._compute_quarantine()
        self._quarantined = q
        redo: dict[int, list[int]] = {}
        candidates = set(self._keys_with_q)
        if q:
            nk = len(self._key_list)
            qa = np.fromiter(q, dtype=np.int64)
            candidates.update(np.flatnonzero(self._key_src[:nk][:, qa].any(axis=1)).tolist())
        cand = np.array(sorted(candidates), dtype=np.int64)
        qa = np.array(sorted(q), dtype=np.int64)
        wanted = _row_sets(self._key_src[cand][:, qa], qa)
        for kc, want in zip(cand.tolist(), wanted, strict=True):
            ks = self._key_list[kc]
            if ks.final_q != want:
                redo.setdefault(ks.d, []).append(kc)
        for d, codes in redo.items():
            self._evaluate(d, codes, q, final=True)
        self._dirty[:] = False
        self._any_dirty = False
        self._clearance_changed = False
        self._gathered = None
        self._sums0 = None
        self._beliefs_cache = None

    def _compute_quarantine(self) -> frozenset[int]:
        cleared = np.full(len(self._src_names), -1, dtype=np.int64)
        for s, v in self._cleared.items():
            c = self._src_code.get(s)
            if c is not None:
                cleared[c] = v
        q, self._trust_evidence = quarantine(list(self._stores.values()), cleared,
                                             self.config)
        return q

    # ----------------------------------------------------------------- queries
    def keys(self) -> list[Hashable]:
        """Every key with at least one stored contribution, in first-seen order."""
        return [ks.key for ks in self._key_list]

    def belief(self, key: Hashable) -> Belief:
        """The belief of one key. Raises NoEstimateError if there is none."""
        self._refresh()
        ks = self._keys.get(key)
        if ks is None:
            raise NoEstimateError(f"no contribution for key {key!r}")
        belief = ks.get()
        if belief is None:
            raise NoEstimateError(f"key {key!r} has no estimate: {ks.note}")
        return belief

    def beliefs(self) -> dict[Hashable, Belief]:
        """Every key that has an estimate. Cheap when nothing changed (cached)."""
        self._refresh()
        if self._beliefs_cache is None:
            self._beliefs_cache = {ks.key: b for ks in self._key_list
                                   if (b := ks.get()) is not None}
        return dict(self._beliefs_cache)

    def trust(self) -> dict[Source, TrustReport]:
        """Per source: accepted / rejected counts with the source included (the evidence),
        faulty flag and evidence text."""
        self._refresh()
        counts = trust_counts(list(self._stores.values()), len(self._src_names))
        out: dict[Source, TrustReport] = {}
        for c, name in sorted(enumerate(self._src_names), key=lambda t: _source_sort_key(t[1])):
            faulty = c in self._quarantined
            acc, rej, con = (int(v) for v in counts[:, c])
            evidence = self._trust_evidence.get(c) if faulty else None
            if evidence is None:
                evidence = f"{rej} of {acc + rej} gated contributions rejected"
            out[name] = TrustReport(name, acc, rej, con, self._invalid_by_source.get(name, 0),
                                    faulty, evidence, self._cleared.get(name, -1))
        for name, n_bad in self._invalid_by_source.items():
            if name not in out and isinstance(name, int | str):
                out[name] = TrustReport(name, 0, 0, 0, n_bad, False,
                                        f"{n_bad} invalid contributions, none stored")
        return out

    def quarantined_sources(self) -> list[Source]:
        self._refresh()
        return sorted((self._src_names[c] for c in self._quarantined), key=_source_sort_key)

    def clear_quarantine(self, source: Source) -> None:
        """Forgive a source: evidence up to its highest seq held so far no longer counts."""
        code = self._src_code.get(source)
        if code is None:
            raise FusionError(f"unknown source {source!r}")
        top = -1
        for st in self._stores.values():
            m = st.live[: st.n] & (st.src[: st.n] == code)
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
        """Per source: highest contiguous seq and holes; plus quarantine clearances."""
        ids = self._sorted_ids()[0]
        codes = ids >> SHIFT
        seqs = ids & LOW
        cuts = np.flatnonzero(np.diff(codes)) + 1
        per = {int(codes[a]): seqs[a:b] for a, b in
               zip(np.r_[0, cuts].tolist(), np.r_[cuts, codes.size].tolist(), strict=True)
               if b > a}
        sources = {self._src_names[c]: SourceSummary.of(v) for c, v in sorted(
            per.items(), key=lambda t: _source_sort_key(self._src_names[t[0]]))}
        return LedgerSummary(sources, dict(self._cleared))

    def missing_from(self, summary: LedgerSummary) -> list[Contribution]:
        """The contributions this ledger holds that `summary` says the other lacks."""
        out: list[Contribution] = []
        ids, where = self._sorted_ids()
        codes = ids >> SHIFT
        want = np.ones(ids.size, dtype=bool)
        for c in np.unique(codes).tolist():
            other = summary.sources.get(self._src_names[c])
            if other is not None:
                m = codes == c
                want[m] = ~other.holds(ids[m] & LOW)
        where = where[want]
        for d in np.unique(where >> SHIFT).tolist():
            st = self._stores[d]
            rows = where[(where >> SHIFT) == d] & LOW
            full = symops.unpack(st.yp[:, rows])
            for j, r in enumerate(rows.tolist()):
                out.append(Contribution.from_information(
                    self._src_names[int(st.src[r])], int(st.seq[r]), int(st.time_us[r]),
                    self._key_list[int(st.keyc[r])].key, full[j], st.yv[:, r].copy(),
                    correlated=bool(st.corr[r])))
        out.sort(key=lambda c: (_source_sort_key(c.source), c.seq))
        return out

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
        return LedgerStats(len(self._where), self._n_duplicates, self._n_replaced,
                           sum(self._invalid_by_field.values()), dict(self._invalid_by_field),
                           dict(self._invalid_by_source), gaps)

    def __len__(self) -> int:
        return len(self._where)

    def _sorted_ids(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids, locations) sorted by composite id (source code, seq)."""
        return self._where.items()


class _LazyList:
    """Python ints from an int array, one at a time (for error messages)."""

    def __init__(self, arr: np.ndarray) -> None:
        self._arr = arr

    def __len__(self) -> int:
        return int(self._arr.shape[0])

    def __getitem__(self, i: int) -> int:
        return int(self._arr[i])


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


class _Evaluation:
    """One evaluation's arrays, per segment (key): everything its Beliefs need, kept until
    each is asked for. Shapes: means (S, d), covs (S, d, d), y_mats (S, d, d),
    y_vecs (S, d), counts (S, 5), t_max (S,); rows (m,) and status (m,) with segment s at
    starts[s]..ends[s]."""

    __slots__ = ("means", "covs", "y_mats", "y_vecs", "conflicts", "counts", "t_max",
                 "store", "rows", "status", "starts", "ends", "names", "rule", "evidence")

    def __init__(self, means: np.ndarray, covs: np.ndarray, y_mats: np.ndarray,
                 y_vecs: np.ndarray, conflicts: dict[int, ConflictReport], counts: np.ndarray,
                 t_max: np.ndarray, store: Store, rows: np.ndarray, status: np.ndarray,
                 starts: np.ndarray, ends: np.ndarray, names: list[Source], rule: Rule,
                 evidence: dict[int, str]) -> None:
        self.means, self.covs, self.y_mats, self.y_vecs = means, covs, y_mats, y_vecs
        self.conflicts, self.counts, self.t_max = conflicts, counts, t_max
        self.store, self.rows, self.status = store, rows, status
        self.starts, self.ends, self.names, self.rule = starts, ends, names, rule
        self.evidence = evidence

    def __call__(self, s: int, key: Hashable, q: frozenset[int]) -> Belief:
        store, names = self.store, self.names
        a, b = int(self.starts[s]), int(self.ends[s])
        ids = IdSource(store.src, store.seq, self.rows[a:b], self.status[a:b], names)
        if q:
            qs = sorted(q, key=lambda c: _source_sort_key(names[c]))
            q_names = tuple(names[c] for c in qs)
            q_evidence = tuple(self.evidence.get(c, "") for c in qs)
        else:
            q_names = q_evidence = ()
        return Belief(key, self.means[s], self.covs[s], self.y_mats[s], self.y_vecs[s],
                      self.rule, self.conflicts.get(s), q_names, int(self.t_max[s]),
                      self.counts[s, :4].tolist(), ids, q_evidence)


def _row_sets(touch: np.ndarray, codes: np.ndarray) -> list[frozenset[int]]:
    """Per row of touch (n, q) bool: the frozenset of codes (q,) where it is True."""
    if touch.shape[0] == 0:
        return []
    if touch.shape[1] == 0:
        return [frozenset()] * touch.shape[0]
    uniq, inv = np.unique(touch, axis=0, return_inverse=True)
    sets = [frozenset(codes[u].tolist()) for u in uniq]
    return [sets[i] for i in inv.reshape(-1).tolist()]


def _source_sort_key(s: Source) -> tuple[int, int, str]:
    return (0, s, "") if isinstance(s, int) else (1, 0, s)
