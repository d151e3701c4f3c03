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
 3. gate again, without the quarantined sources, every key they contributed to;
 4. fuse the accepted rows (information sum), then fold in correlated contributions by
    covariance intersection.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.ci import covariance_intersection
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.contribution import (
    SEQ_LIMIT,
    Contribution,
    Source,
    canonicalize,
    canonicalize_arrays,
    check_header,
)
from droneswarm.fusion.errors import FusionError, InvalidContributionError
from droneswarm.fusion.gating import Rows, chi2_bound, distinct_sources, fused, gate
from droneswarm.fusion.results import (
    AddManyResult,
    AddResult,
    Belief,
    Cluster,
    ConflictReport,
    LedgerStats,
    Rule,
    TrustReport,
    _Ids,
)
from droneswarm.fusion.store import (
    ACCEPTED,
    CONFLICTING,
    PENDING,
    QUARANTINED,
    REJECTED,
    Store,
)
from droneswarm.fusion.summary import LedgerSummary, SourceSummary

SHIFT = 40  # composite id = source code << 40 | seq


class NoEstimateError(FusionError, KeyError):
    """A key has no belief: unknown, or every contribution was rejected or excluded."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "no estimate"


@dataclass
class _KeyState:
    key: Hashable
    code: int
    d: int
    order: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    comp: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    rank_version: int = -1
    pending: list[np.ndarray] = field(default_factory=list)
    sources: set[int] = field(default_factory=set)
    dirty: bool = True
    final_q: frozenset[int] | None = None  # quarantined sources the cached belief excluded
    conflict: ConflictReport | None = None
    belief: Belief | None = None
    note: str = ""


class Ledger:
    """Exactly-once set of contributions with lazily computed, order-independent beliefs."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config if config is not None else FusionConfig()
        self._src_code: dict[Source, int] = {}
        self._src_names: list[Source] = []
        self._rank = np.zeros(0, dtype=np.int64)
        self._rank_version = 0
        self._stores: dict[int, Store] = {}
        self._keys: dict[Hashable, _KeyState] = {}
        self._key_list: list[_KeyState] = []
        self._row_of: dict[int, tuple[int, int]] = {}  # composite id -> (d, row)
        self._cleared: dict[Source, int] = {}
        self._quarantined: frozenset[int] = frozenset()
        self._trust_evidence: dict[int, str] = {}
        self._dirty = False
        self._beliefs_cache: dict[Hashable, Belief] | None = None
        self._n_duplicates = 0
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
            order = sorted(range(len(self._src_names)), key=lambda c: _source_sort_key(
                self._src_names[c]))
            rank = np.empty(len(order), dtype=np.int64)
            rank[order] = np.arange(len(order))
            self._rank = rank
            self._rank_version += 1
        return code

    def _key_state(self, key: Hashable, d: int) -> _KeyState:
        ks = self._keys.get(key)
        if ks is None:
            ks = _KeyState(key, len(self._key_list), d)
            self._keys[key] = ks
            self._key_list.append(ks)
        return ks

    def _store(self, d: int) -> Store:
        st = self._stores.get(d)
        if st is None:
            st = self._stores[d] = Store(d)
        return st

    # ----------------------------------------------------------------- adding
    def add(self, c: Contribution, now_us: int | None = None) -> AddResult:
        """Add one contribution. now_us (same clock as time_us) enables the future check."""
        res = self._ingest([c], now_us)
        return res[0]

    def add_many(self, cs: Iterable[Contribution], now_us: int | None = None) -> AddManyResult:
        """Add a batch (validated and converted together: much faster than add per item)."""
        results = self._ingest(list(cs), now_us)
        errors = tuple(r.error for r in results if r.error is not None)
        return AddManyResult(sum(r.ok for r in results),
                             sum(r.status == "duplicate" for r in results), len(errors), errors)

    def add_arrays(
        self, sources: Sequence[Source] | Source, seqs: Any, times_us: Any, keys: Any,
        means: Any, covs: Any, now_us: int | None = None,
    ) -> AddManyResult:
        """Columnar batch of mean + covariance contributions, all of one dimension d.

        sources: one source or (n,); seqs, times_us: (n,) ints; keys: one key or (n,);
        means: (n, d); covs: (n, d, d).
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
        src_list = ([sources] * n if isinstance(sources, int | str)
                    else list(sources))  # type: ignore[arg-type]
        key_list = keys if isinstance(keys, list) else [keys] * n
        if len(src_list) != n or len(key_list) != n:
            raise InvalidContributionError("sources", f"sources and keys need {n} entries")

        def describe(i: int) -> tuple[object, object, object]:
            return src_list[i], int(seq[i]), key_list[i]

        canon = canonicalize_arrays(vec, mat, np.ones(n, dtype=bool), self.config,
                                    describe=describe)
        errors: list[InvalidContributionError] = [e for _i, e in canon.bad]
        ok = canon.ok.copy()
        bad_seq = (seq < 0) | (seq >= SEQ_LIMIT)
        if now_us is not None:
            future = t_us > now_us + self.config.max_future_us
        else:
            future = np.zeros(n, dtype=bool)
        for i in np.flatnonzero(ok & (bad_seq | future)).tolist():
            field_name = "seq" if bad_seq[i] else "time_us"
            reason = ("must be an int in [0, 2^40)" if bad_seq[i]
                      else f"is {int(t_us[i]) - now_us} us in the future")  # type: ignore[operator]
            errors.append(InvalidContributionError(field_name, reason, *describe(i)))
        ok &= ~(bad_seq | future)
        for i in np.flatnonzero(ok).tolist():
            ks = self._keys.get(key_list[i])
            if ks is not None and ks.d != d:
                ok[i] = False
                errors.append(InvalidContributionError(
                    "mean", f"has dimension {d} but key {key_list[i]!r} has dimension {ks.d}",
                    *describe(i)))
        for e in errors:
            self._count_invalid(e)
        idx = np.flatnonzero(ok)
        codes = np.array([self._code(s) for s in src_list], dtype=np.int64)
        accepted, dups = self._insert(
            d, idx, codes, seq, t_us, [key_list[i] for i in idx.tolist()],
            np.zeros(n, dtype=bool), canon.yp, canon.yv)
        return AddManyResult(accepted, dups, len(errors), tuple(errors))

    def _count_invalid(self, e: InvalidContributionError) -> None:
        self._invalid_by_field[e.field] = self._invalid_by_field.get(e.field, 0) + 1
        src = e.source if isinstance(e.source, int | str) else repr(e.source)
        self._invalid_by_source[src] = self._invalid_by_source.get(src, 0) + 1

    def _ingest(self, cs: list[Contribution], now_us: int | None) -> list[AddResult]:
        results: list[AddResult | None] = [None] * len(cs)
        groups: dict[int, list[int]] = {}
        # A new key takes the dimension of its first well-formed contribution.
        dims: dict[Hashable, int] = {}
        for i, c in enumerate(cs):
            if not isinstance(c, Contribution):
                err = InvalidContributionError("contribution", f"is a {type(c).__name__}")
                self._count_invalid(err)
                results[i] = AddResult("invalid", (None, None), err)
                continue
            dim = None
            if _hashable(c.key):
                ks = self._keys.get(c.key)
                dim = ks.d if ks is not None else dims.get(c.key)
            err = check_header(c, self.config, now_us, dim)
            if err is not None:
                self._count_invalid(err)
                results[i] = AddResult("invalid", c.id, err)
                continue
            dims.setdefault(c.key, c.dim)
            groups.setdefault(c.dim, []).append(i)
        for d, members in groups.items():
            batch = [cs[i] for i in members]
            canon = canonicalize(batch, d, self.config)
            for j, err in canon.bad:
                self._count_invalid(err)
                results[members[j]] = AddResult("invalid", batch[j].id, err)
            good = np.flatnonzero(canon.ok)
            if good.size == 0:
                continue
            goods = [batch[j] for j in good.tolist()]
            n = len(batch)
            codes = np.zeros(n, dtype=np.int64)
            codes[good] = [self._code(c.source) for c in goods]
            seq = np.array([c.seq for c in batch], dtype=np.int64)
            t_us = np.array([c.time_us for c in batch], dtype=np.int64)
            corr = np.array([c.correlated for c in batch], dtype=bool)
            status = self._insert(d, good, codes, seq, t_us, [c.key for c in goods], corr,
                                  canon.yp, canon.yv, per_item=True)
            for j, st in zip(good.tolist(), status, strict=True):
                results[members[j]] = AddResult(st[0], batch[j].id, replaced=st[1])
        return [r if r is not None else AddResult("invalid", (None, None)) for r in results]

    def _insert(self, d: int, idx: np.ndarray, codes: np.ndarray, seq: np.ndarray,
                t_us: np.ndarray, keys: list[Hashable], corr: np.ndarray, yp: np.ndarray,
                yv: np.ndarray, per_item: bool = False) -> Any:
        """Store rows idx (valid) of a canonical batch; dedup by composite id."""
        store = self._store(d)
        comp = (codes[idx] << SHIFT) | seq[idx]
        comp_list = comp.tolist()
        row_of = self._row_of
        fresh: list[int] = []
        seen_here: set[int] = set()
        status: list[tuple[str, bool]] = []
        n_dup = 0
        for j, cid in enumerate(comp_list):
            if cid in row_of or cid in seen_here:
                n_dup += 1
                status.append(("duplicate", self._maybe_replace(cid, d, idx[j], t_us, corr,
                                                                yp, yv, keys[j])))
                continue
            seen_here.add(cid)
            fresh.append(j)
            status.append(("accepted", False))
        self._n_duplicates += n_dup - sum(s[1] for s in status)
        if fresh:
            sel = idx[np.array(fresh, dtype=np.int64)]
            kcodes = np.empty(len(fresh), dtype=np.int64)
            last_key: Hashable = object()
            last_ks: _KeyState | None = None
            for m, j in enumerate(fresh):
                k = keys[j]
                if last_ks is None or k != last_key:
                    last_ks = self._key_state(k, d)
                    last_key = k
                kcodes[m] = last_ks.code
            rows = store.append(codes[sel], seq[sel], t_us[sel], kcodes, corr[sel],
                                yp[:, sel], yv[:, sel])
            row_of.update(zip(comp[fresh].tolist(), ((d, r) for r in rows.tolist()),
                              strict=True))
            self._attach(kcodes, rows, codes[sel])
        if per_item:
            return [("accepted", True) if s[1] else s for s in status]
        return len(fresh), n_dup

    def _attach(self, kcodes: np.ndarray, rows: np.ndarray, srcs: np.ndarray) -> None:
        groups: list[tuple[int, Any]]
        if kcodes.size and (kcodes == kcodes[0]).all():
            groups = [(int(kcodes[0]), slice(None))]
        else:
            order = np.argsort(kcodes, kind="stable")
            ks_sorted = kcodes[order]
            cuts = np.flatnonzero(np.diff(ks_sorted)) + 1
            groups = [(int(ks_sorted[a]), order[a:b]) for a, b in
                      zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(order)].tolist(),
                          strict=True)]
        for kc, sel in groups:
            ks = self._key_list[kc]
            ks.pending.append(rows[sel])
            ks.sources.update(np.unique(srcs[sel]).tolist())
            ks.dirty = True
        self._dirty = True
        self._beliefs_cache = None

    def _maybe_replace(self, cid: int, d: int, i: int, t_us: np.ndarray, corr: np.ndarray,
                       yp: np.ndarray, yv: np.ndarray, key: Hashable) -> bool:
        """Same id seen again: keep whichever content has the smaller bits (order-free)."""
        where = self._row_of.get(cid)
        if where is None or where[0] != d:
            return False
        store = self._stores[d]
        row = where[1]
        new = (yp[:, i].tobytes() + yv[:, i].tobytes()
               + int(t_us[i]).to_bytes(8, "little", signed=True) + bytes([bool(corr[i])]))
        old = store.content(row)
        old_key = self._key_list[int(store.keyc[row])].key
        if new == old and key == old_key:
            return False
        if (new, repr(key)) >= (old, repr(old_key)):
            self._n_replaced += 1
            return False
        # The new content wins: retire the old row, store the new one.
        store.live[row] = False
        ks_old = self._key_list[int(store.keyc[row])]
        self._flush_pending(ks_old)
        keep = ks_old.order != row
        ks_old.order, ks_old.comp = ks_old.order[keep], ks_old.comp[keep]
        ks_old.dirty = True
        del self._row_of[cid]
        code, seq = cid >> SHIFT, cid & ((1 << SHIFT) - 1)
        self._insert(d, np.array([0]), np.array([code]), np.array([seq]),
                     t_us[i: i + 1], [key], corr[i: i + 1], yp[:, i: i + 1], yv[:, i: i + 1])
        self._n_replaced += 1
        return True

    # ----------------------------------------------------------------- ordering
    def _flush_pending(self, ks: _KeyState) -> None:
        store = self._stores[ks.d]
        if ks.rank_version != self._rank_version:
            rows = np.concatenate([ks.order, *ks.pending]) if ks.pending else ks.order
            comp = (self._rank[store.src[rows]] << SHIFT) | store.seq[rows]
            perm = np.argsort(comp, kind="stable")
            ks.order, ks.comp = rows[perm], comp[perm]
            ks.rank_version = self._rank_version
        elif ks.pending:
            new = np.concatenate(ks.pending)
            comp = (self._rank[store.src[new]] << SHIFT) | store.seq[new]
            perm = np.argsort(comp, kind="stable")
            new, comp = new[perm], comp[perm]
            pos = np.searchsorted(ks.comp, comp)
            ks.order = np.insert(ks.order, pos, new)
            ks.comp = np.insert(ks.comp, pos, comp)
        ks.pending = []

    # ----------------------------------------------------------------- evaluation
    def _evaluate(self, d: int, kss: list[_KeyState], exclude: frozenset[int],
                  final: bool) -> None:
        """Gate and fuse keys of dimension d, excluding sources `exclude`."""
        store = self._stores[d]
        for ks in kss:
            self._flush_pending(ks)
        lens = np.array([len(ks.order) for ks in kss], dtype=np.int64)
        idx = np.concatenate([ks.order for ks in kss]) if kss else np.zeros(0, np.int64)
        seg = np.repeat(np.arange(len(kss)), lens)
        rows = Rows(seg, len(kss), self._rank[store.src[idx]], store.yp[:, idx],
                    store.yv[:, idx], store.pp[:, idx], store.xv[:, idx])
        src = store.src[idx]
        corr = store.corr[idx]
        excluded = (np.isin(src, np.fromiter(exclude, dtype=np.int64)) if exclude
                    else np.zeros(idx.size, dtype=bool))
        eligible = ~corr & ~excluded
        active, _d2, sums = gate(rows, eligible, d, self.config)
        status = np.where(active, ACCEPTED, REJECTED).astype(np.int8)
        status[excluded] = QUARANTINED
        status[corr & ~excluded] = PENDING
        conflicts = self._conflicts(rows, eligible & ~active, active, sums, d, idx, src, status)
        if final:
            store.status[idx] = status
        else:
            store.status0[idx] = status
            store.status[idx] = status
        p_all, x_all, ok_all = fused(sums[0], sums[1])
        starts = np.r_[0, np.cumsum(lens)]
        for s, ks in enumerate(kss):
            sl = slice(int(starts[s]), int(starts[s + 1]))
            ks.conflict = conflicts.get(s)
            ks.belief = self._make_belief(
                ks, store, idx[sl], status[sl], corr[sl], sums[0][:, s], sums[1][:, s],
                p_all[:, s], x_all[:, s], bool(ok_all[s]) and sums[2][s] > 0, exclude)
            if final:
                store.status[idx[sl]] = status[sl]
            ks.final_q = exclude & ks.sources if final else frozenset()
            ks.dirty = False

    def _conflicts(self, rows: Rows, rest: np.ndarray, active: np.ndarray,
                   sums: tuple[np.ndarray, np.ndarray, np.ndarray], d: int, idx: np.ndarray,
                   src: np.ndarray, status: np.ndarray) -> dict[int, ConflictReport]:
        """Gate the rejected rows again; a strong second cluster is a conflict, not outliers."""
        out: dict[int, ConflictReport] = {}
        if not rest.any():
            return out
        cfg = self.config
        second, _d2b, sums_b = gate(rows, rest, d, cfg)
        n1, n2 = sums[2], sums_b[2]
        s1, s2 = distinct_sources(rows, active), distinct_sources(rows, second)
        p1, x1, ok1 = fused(sums[0], sums[1])
        p2, x2, ok2 = fused(sums_b[0], sums_b[1])
        s_inv, ok_s = symops.inv(p1 + p2)
        dist = symops.quad(s_inv, x1 - x2)
        bound = chi2_bound(cfg.gate_confidence, d)
        apart = (n2 >= 1) & ok1 & ok2 & ok_s & (dist > bound)
        for s in np.flatnonzero(apart).tolist():
            in_seg = rows.seg == s
            a_rows, b_rows = in_seg & active, in_seg & second
            # Rank clusters: more sources, then more contributions, then the lowest id.
            rank_a = (-int(s1[s]), -int(n1[s]), int(np.flatnonzero(a_rows)[0]))
            rank_b = (-int(s2[s]), -int(n2[s]), int(np.flatnonzero(b_rows)[0]))
            swap = rank_b < rank_a
            major_n, minor_n = (n2[s], n1[s]) if swap else (n1[s], n2[s])
            major_s, minor_s = (s2[s], s1[s]) if swap else (s1[s], s2[s])
            conflict = bool(minor_n >= cfg.conflict_min_fraction * major_n
                            and (minor_s >= cfg.conflict_min_sources or minor_s >= major_s))
            minor_rows = a_rows if swap else b_rows
            major_rows = b_rows if swap else a_rows
            status[major_rows] = ACCEPTED
            status[minor_rows] = CONFLICTING if conflict else REJECTED
            if swap:
                active[a_rows], active[b_rows] = False, True
                sums[0][:, s], sums[1][:, s] = sums_b[0][:, s], sums_b[1][:, s]
                sums[2][s] = sums_b[2][s]
            if not conflict:
                continue
            ca = self._cluster(x1[:, s], p1[:, s], idx[a_rows], src[a_rows], d)
            cb = self._cluster(x2[:, s], p2[:, s], idx[b_rows], src[b_rows], d)
            if swap:
                ca, cb = cb, ca
            out[s] = ConflictReport((ca, cb), float(dist[s]), bound)
        return out

    def _cluster(self, x: np.ndarray, p: np.ndarray, rows: np.ndarray, src: np.ndarray,
                 d: int) -> Cluster:
        store = self._stores[d]
        srcs = tuple(sorted({self._src_names[c] for c in src.tolist()}, key=_source_sort_key))
        ids = tuple((self._src_names[c], q) for c, q in
                    zip(store.src[rows].tolist(), store.seq[rows].tolist(), strict=True))
        return Cluster(np.array(x), symops.unpack(p[:, None])[0], int(rows.size), srcs, ids)

    def _make_belief(self, ks: _KeyState, store: Store, rows: np.ndarray, status: np.ndarray,
                     corr: np.ndarray, ysum: np.ndarray, yvec: np.ndarray, p: np.ndarray,
                     x: np.ndarray, have: bool, exclude: frozenset[int]) -> Belief | None:
        rule: Rule = "information-sum"
        y_mat = symops.unpack(ysum[:, None])[0]
        cov = symops.unpack(p[:, None])[0]
        mean, y_vec = np.array(x), np.array(yvec)
        pend = np.flatnonzero(status == PENDING)
        if pend.size:
            # Correlated contributions: gate against the running estimate, fuse by CI, in
            # canonical order.
            bound = chi2_bound(self.config.gate_confidence, ks.d)
            for j in pend.tolist():
                r = rows[j]
                xc = store.xv[:, r]
                pc = symops.unpack(store.pp[:, r: r + 1])[0]
                if not have:
                    mean, cov, have, ok = xc.copy(), pc, True, True
                else:
                    diff = xc - mean
                    ok = float(diff @ np.linalg.solve(cov + pc, diff)) <= bound
                    if ok:
                        res = covariance_intersection(
                            [(mean, cov), (xc, pc)], criterion=self.config.ci_criterion)
                        mean, cov = res.mean, res.cov
                status[j] = ACCEPTED if ok else REJECTED
                if ok:
                    rule = "covariance-intersection"
            if rule == "covariance-intersection":
                y_mat = np.linalg.inv(cov)
                y_mat = (y_mat + y_mat.T) / 2.0
                y_vec = y_mat @ mean
        if not have:
            reasons = {int(v) for v in status.tolist()}
            ks.note = ("every contribution is quarantined" if reasons == {QUARANTINED}
                       else "no contribution passed the gate")
            return None
        ids = {name: _Ids(store.src[rows[status == code]], store.seq[rows[status == code]],
                          self._src_names)
               for name, code in (("accepted", ACCEPTED), ("rejected", REJECTED),
                                  ("conflicting", CONFLICTING), ("quarantined", QUARANTINED))}
        acc_t = store.time_us[rows[status == ACCEPTED]]
        q_names = tuple(sorted((self._src_names[c] for c in exclude & ks.sources),
                               key=_source_sort_key))
        return Belief(ks.key, mean, cov, y_mat, y_vec, rule, ks.conflict, q_names,
                      int(acc_t.max()) if acc_t.size else 0, ids)

    def _refresh(self) -> None:
        if not self._dirty:
            return
        dirty = [ks for ks in self._key_list if ks.dirty]
        by_dim: dict[int, list[_KeyState]] = {}
        for ks in dirty:
            by_dim.setdefault(ks.d, []).append(ks)
        for d, kss in by_dim.items():
            self._evaluate(d, kss, frozenset(), final=False)
        q = self._compute_quarantine()
        self._quarantined = q
        redo: dict[int, list[_KeyState]] = {}
        for ks in self._key_list:
            want = q & ks.sources
            if ks.final_q != want:
                redo.setdefault(ks.d, []).append(ks)
        for d, kss in redo.items():
            self._evaluate(d, kss, q, final=True)
        self._dirty = False
        self._beliefs_cache = None

    def _compute_quarantine(self) -> frozenset[int]:
        cfg = self.config
        n_src = len(self._src_names)
        cleared = np.full(n_src, -1, dtype=np.int64)
        for s, v in self._cleared.items():
            c = self._src_code.get(s)
            if c is not None:
                cleared[c] = v
        rej = np.zeros(n_src)
        for st in self._stores.values():
            n = st.n
            counted = st.live[:n] & (st.seq[:n] > cleared[st.src[:n]])
            rej += np.bincount(st.src[:n], weights=counted & (st.status0[:n] == REJECTED),
                               minlength=n_src)
        out: set[int] = set()
        self._trust_evidence = {}
        for c in np.flatnonzero(rej >= cfg.quarantine_min_count).tolist():
            seqs, bad = [], []
            for st in self._stores.values():
                n = st.n
                m = st.live[:n] & (st.src[:n] == c) & (st.seq[:n] > cleared[c])
                m &= (st.status0[:n] == REJECTED) | (st.status0[:n] == ACCEPTED)
                seqs.append(st.seq[:n][m])
                bad.append(st.status0[:n][m] == REJECTED)
            sq, bd = np.concatenate(seqs), np.concatenate(bad)
            order = np.argsort(sq, kind="stable")
            r = np.cumsum(bd[order])
            t = np.arange(1, sq.size + 1)
            hit = np.flatnonzero((r >= cfg.quarantine_min_count)
                                 & (r >= cfg.quarantine_rejection_rate * t))
            if hit.size:
                k = int(hit[0])
                out.add(c)
                self._trust_evidence[c] = (
                    f"quarantined: {int(r[k])} of the first {k + 1} gated contributions after "
                    f"seq {int(cleared[c])} were rejected by the chi-squared gate "
                    f"(>= {cfg.quarantine_rejection_rate:.0%} with >= "
                    f"{cfg.quarantine_min_count} rejections), crossing at seq "
                    f"{int(sq[order][k])}; overall {int(r[-1])} of {sq.size} rejected")
        return frozenset(out)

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
        if ks.belief is None:
            raise NoEstimateError(f"key {key!r} has no estimate: {ks.note}")
        return ks.belief

    def beliefs(self) -> dict[Hashable, Belief]:
        """Every key that has an estimate. Cheap when nothing changed (cached)."""
        self._refresh()
        if self._beliefs_cache is None:
            self._beliefs_cache = {ks.key: ks.belief for ks in self._key_list
                                   if ks.belief is not None}
        return dict(self._beliefs_cache)

    def trust(self) -> dict[Source, TrustReport]:
        """Per source: round-0 accepted / rejected counts, faulty flag and evidence."""
        self._refresh()
        n_src = len(self._src_names)
        counts = np.zeros((3, n_src), dtype=np.int64)
        for st in self._stores.values():
            n = st.n
            for i, code in enumerate((ACCEPTED, REJECTED, CONFLICTING)):
                m = st.live[:n] & (st.status0[:n] == code)
                counts[i] += np.bincount(st.src[:n][m], minlength=n_src)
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
            m = st.src[: st.n] == code
            if m.any():
                top = max(top, int(st.seq[: st.n][m].max()))
        self._set_cleared(source, top)

    def _set_cleared(self, source: Source, through: int) -> None:
        if through > self._cleared.get(source, -1):
            self._cleared[source] = through
            self._dirty = True
            self._beliefs_cache = None

    # ----------------------------------------------------------------- replication
    def summary(self) -> LedgerSummary:
        """Per source: highest contiguous seq and holes; plus quarantine clearances."""
        per: dict[int, list[np.ndarray]] = {}
        for st in self._stores.values():
            n = st.n
            live = st.live[:n]
            for c in np.unique(st.src[:n][live]).tolist():
                per.setdefault(c, []).append(st.seq[:n][live & (st.src[:n] == c)])
        sources = {self._src_names[c]: SourceSummary.of(np.unique(np.concatenate(v)))
                   for c, v in sorted(per.items(), key=lambda t: _source_sort_key(
                       self._src_names[t[0]]))}
        return LedgerSummary(sources, dict(self._cleared))

    def missing_from(self, summary: LedgerSummary) -> list[Contribution]:
        """The contributions this ledger holds that `summary` says the other lacks."""
        out: list[Contribution] = []
        for st in self._stores.values():
            n = st.n
            live = np.flatnonzero(st.live[:n])
            want = np.ones(live.size, dtype=bool)
            src = st.src[live]
            for c in np.unique(src).tolist():
                other = summary.sources.get(self._src_names[c])
                if other is not None:
                    m = src == c
                    want[m] = ~other.holds(st.seq[live[m]])
            rows = live[want]
            full = symops.unpack(st.yp[:, rows]) if rows.size else np.zeros((0, st.d, st.d))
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
        out = Ledger(self.config)
        out.add_many(self.missing_from(LedgerSummary()))
        out._cleared = dict(self._cleared)
        out._dirty = True
        return out

    @property
    def stats(self) -> LedgerStats:
        gaps = {s: v.n_missing for s, v in self.summary().sources.items()}
        return LedgerStats(len(self._row_of), self._n_duplicates, self._n_replaced,
                           sum(self._invalid_by_field.values()), dict(self._invalid_by_field),
                           dict(self._invalid_by_source), gaps)

    def __len__(self) -> int:
        return len(self._row_of)


def _source_sort_key(s: Source) -> tuple[int, int, str]:
    return (0, s, "") if isinstance(s, int) else (1, 0, s)


def _hashable(key: object) -> bool:
    try:
        hash(key)
    except TypeError:
        return False
    return True
