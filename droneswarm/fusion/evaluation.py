"""Evaluation: gate, conflict search, evidence and fusion of a batch of keys.

Each key is evaluated with a set of excluded (quarantined) sources: their rows are not
fused but still tested against the fusion of the others, so their evidence keeps
accumulating (and can clear). The output per key (KeyEval) holds the row statuses, the
fused sums, the conflict report and one evidence row per source block (see EVIDENCE):
everything trust.py needs, and a function of (the key's rows, the excluded set, the
clearances) only, so it can be cached per (key, excluded set) and reused by the ledger
whenever only other keys changed. The robust-start centre of each long source block (its
median) depends on that block's rows only, so the caller keeps it across evaluations
(`centres`) and a query after one new contribution takes one block's median, not all.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.ci import covariance_intersection
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.contribution import Source
from droneswarm.fusion.gating import chi2_bound
from droneswarm.fusion.results import Belief, Cluster, ConflictReport, IdSource, Rule
from droneswarm.fusion.robust import (
    Rows,
    Verdict,
    block_test_reference,
    fused_fast,
    gate,
    group_sums,
    verdict,
)
from droneswarm.fusion.store import (
    ACCEPTED,
    CONFLICTING,
    PENDING,
    QUARANTINED,
    REJECTED,
    Store,
)

# Columns of a KeyEval's evidence (one row per source block on the key), all int64.
EVIDENCE = ("tested", "rejected", "accepted", "conflicting", "d2q", "dof", "blocks",
            "minority", "present")
E_TESTED, E_REJECTED, E_ACCEPTED, E_CONFLICTING, E_D2Q, E_DOF, E_BLOCKS, E_MINORITY, \
    E_PRESENT = range(len(EVIDENCE))
D2_SCALE = 1 << 20  # block distances are summed as integers of 2^-20 (exact, any order)
D2_CAP = 1e9  # one key adds at most this much
INT64_MIN = int(np.iinfo(np.int64).min)  # seg_summary's "no accepted row"


@dataclass
class KeyEval:
    """One key evaluated with `excluded` sources. idx (m,): its live rows in canonical
    order, status (m,); y_mat (d, d), y_vec (d,), mean (d,), cov (d, d) or None (see
    note); codes (b,) source code of each block, evidence (b, len(EVIDENCE))."""

    key: Hashable
    excluded: frozenset[int]
    idx: np.ndarray
    status: np.ndarray
    estimate: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None
    rule: Rule
    conflict: ConflictReport | None
    codes: np.ndarray
    evidence: np.ndarray
    time_us: int
    n_equivocated: int
    note: str = ""
    generation: int = -1  # the ledger's refresh generation `cached` was built in
    counts: list[int] | None = None  # rows accepted, rejected, conflicting, quarantined
    cached: Belief | None = field(default=None, repr=False)

    def belief(self, store: Store, names: Sequence[Source], q_names: tuple[Source, ...],
               q_evidence: tuple[str, ...], equivocated: tuple[tuple[Source, int], ...],
               ) -> Belief | None:
        if self.estimate is None:
            return None
        mean, cov, y_mat, y_vec = self.estimate
        counts = (self.counts if self.counts is not None
                  else np.bincount(self.status, minlength=5)[:4].tolist())
        ids = IdSource(store.src, store.seq, self.idx, self.status, names)
        return Belief(self.key, mean, cov, y_mat, y_vec, self.rule, self.conflict, q_names,
                      self.time_us, counts, ids, q_evidence, equivocated)


ClusterFn = Callable[[np.ndarray, np.ndarray, np.ndarray], Cluster]


Centres = dict[int, tuple[float, float, float]]
CENTRE_MIN_ROWS = 64  # blocks at least this long keep their robust-start centre


def evaluate(store: Store, keys: Sequence[tuple[Hashable, np.ndarray, frozenset[int], int]],
             cleared: np.ndarray, rank: np.ndarray, names: Sequence[Source],
             config: FusionConfig, centres: Sequence[Centres | None] | None = None,
             cols: np.ndarray | None = None) -> list[KeyEval]:
    """Evaluate keys [(key, live rows in canonical order, excluded codes, n equivocated)]
    of one store together (vectorised over all their rows). Sums that overflow give
    non-finite numbers, masked by the ok flags and refused as estimates (see the note).

    centres (one per key, optional): per source code, the robust-start centre of that
    source's block on the key (the median of its testable rows' means), which only
    changes when the block's rows do; blocks found there are not taken the median of
    again, and long blocks computed here are put there (the caller drops a source's
    entry when its rows on the key change). cols: for one key, its rows' records
    gathered component-major (robust.Rows.cols), if the caller keeps them."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _evaluate(store, keys, cleared, rank, names, config, centres, cols)


def _known_centres(centres: Sequence[Centres | None] | None, blk_seg: np.ndarray,
                   blk_src: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The centres already known, as gate3 takes them: (3, B) values, (B,) known."""
    if centres is None or not any(centres):
        return None
    nb = blk_seg.shape[0]
    vals, known = np.zeros((3, nb)), np.zeros(nb, dtype=bool)
    if len(centres) == 1:  # one key: every block is its
        blocks: list[int] = list(range(nb))
    else:
        segs = [s for s, c in enumerate(centres) if c]
        blocks = np.flatnonzero(np.isin(blk_seg, segs)).tolist()
    seg_of, src_of = blk_seg.tolist(), blk_src.tolist()
    for b in blocks:
        got = centres[seg_of[b]].get(src_of[b])  # type: ignore[union-attr]
        if got is not None:
            vals[:, b] = got
            known[b] = True
    return vals, known


def _keep_centres(centres: Sequence[Centres | None] | None, found: tuple[np.ndarray, ...],
                  known: np.ndarray | None, blk_len: np.ndarray, blk_seg: np.ndarray,
                  blk_src: np.ndarray) -> None:
    if centres is None:
        return
    vals, has = found
    new = has & (blk_len >= CENTRE_MIN_ROWS)
    if known is not None:
        new &= ~known
    for b in np.flatnonzero(new).tolist():
        cache = centres[int(blk_seg[b])]
        if cache is not None:
            cache[int(blk_src[b])] = (float(vals[0, b]), float(vals[1, b]), float(vals[2, b]))


def _evaluate(store: Store, keys: Sequence[tuple[Hashable, np.ndarray, frozenset[int], int]],
              cleared: np.ndarray, rank: np.ndarray, names: Sequence[Source],
              config: FusionConfig, centres: Sequence[Centres | None] | None,
              cols: np.ndarray | None) -> list[KeyEval]:
    from droneswarm.fusion.kernels import layout, seg_summary

    d, k = store.d, store.k
    sizes = np.array([len(x[1]) for x in keys], dtype=np.int64)
    idx = (np.concatenate([x[1] for x in keys]) if len(keys) > 1 else
           keys[0][1].astype(np.int64, copy=False) if keys else np.zeros(0, dtype=np.int64))
    nseg = len(keys)
    m = idx.size
    src, corr, counted, seg, blk, blk_first, *bounds = layout(
        idx, sizes, store.src, store.corr, store.seq, cleared)
    blk_seg, blk_src = seg[blk_first], src[blk_first]
    rows = Rows(seg, nseg, blk, blk_seg, idx, store.rec, k, d, cols, tuple(bounds))
    excl_b = _excluded_blocks(keys, blk_seg, blk_src)  # all False when nothing is excluded
    any_excluded = bool(excl_b.any())
    if any_excluded:
        excluded = excl_b[blk]
        eligible = ~corr & ~excluded
    else:
        excluded = np.zeros(m, dtype=bool)
        eligible = ~corr
    testable = ~corr
    thr = chi2_bound(config.fuse_confidence, d)
    thr_e = chi2_bound(config.gate_confidence, d)  # evidence: a rejection
    known = _known_centres(centres, blk_seg, blk_src) if k == 6 else None
    res = gate(rows, eligible, d, config.fuse_confidence, config.gate_max_steps,
               config.gate_block_confidence, known)
    if res.centres is not None and not (known is not None and known[1].all()):
        _keep_centres(centres, res.centres, None if known is None else known[1],
                      bounds[3] - bounds[2], blk_seg, blk_src)
    active, sums, v = res.active, res.sums, res.verdict
    # The rows left out, per key (active rows are testable); too few for a second
    # cluster anywhere (the usual case) means no conflict search (_conflicts' own test).
    has_corr = bool(corr.any())
    n_test = sizes if not has_corr else np.bincount(seg, weights=testable, minlength=nseg)
    n_rest = n_test - sums[2]
    if ((n_rest > 0) & (n_rest >= config.conflict_min_fraction * sums[2])).any():
        minor, conflicts, swapped = _conflicts(rows, testable & ~active, active, sums,
                                               excluded, config, d, store, idx, names, rank)
    else:
        minor, conflicts, swapped = np.zeros(m, dtype=bool), {}, None
    if swapped is not None:
        active = swapped
        sums = group_sums(rows, active, seg, nseg)
        v = verdict(rows, active, thr)
    # Evidence, on the rows counted after each source's clearance.
    if conflicts:
        conflict_seg = np.zeros(nseg, dtype=bool)
        conflict_seg[list(conflicts)] = True
        minor_c = minor & conflict_seg[seg]
    else:
        minor_c = np.zeros(m, dtype=bool)
    thr_b = chi2_bound(config.gate_block_confidence, d)
    r0, r1, _b0, _b1, b_starts, b_ends = bounds
    per: np.ndarray | None = None
    if k == 6 and m:
        from droneswarm.fusion.kernels import finish3

        bs = res.block_sums if swapped is None else None
        if bs is None:
            bs = (np.zeros((6, 0)), np.zeros((3, 0)), np.zeros(0, dtype=np.int64))
        b0, b1 = bounds[2], bounds[3]
        status, cnts, d2b, tested_b, t_max_all, pending, all_q, per = finish3(
            rows.cols, b0, b1, b_starts, b_ends, active, excluded, corr, minor_c, counted,
            v.d2, v.tested, v.others_p, v.others_x, v.others_ok, thr_e, thr_b, bs[0], bs[1],
            bs[2], swapped is None and res.block_sums is not None, idx, store.time_us,
            not has_corr and not any_excluded and not conflicts
            and bool(counted.all()))
    else:
        status, cnts, d2b, tested_b = finish_reference(rows, active, excluded, corr, minor_c,
                                                       counted, v, thr_e, thr_b)
        t_max_all, pending, all_q = seg_summary(status, idx, store.time_us, r0, r1, ACCEPTED,
                                                PENDING, QUARANTINED)
    nb = rows.nblk
    ev = np.zeros((nb, len(EVIDENCE)), dtype=np.int64)
    ev[:, E_TESTED: E_CONFLICTING + 1] = cnts[:, :4]  # EVIDENCE's order, see finish_reference
    ev[:, E_MINORITY: E_PRESENT + 1] = cnts[:, 4:]
    ev[:, E_D2Q] = np.where(tested_b, np.rint(np.minimum(d2b, D2_CAP) * D2_SCALE), 0)
    ev[:, E_DOF] = np.where(tested_b, d, 0)
    ev[:, E_BLOCKS] = tested_b
    # Fusion.
    if k == 6:
        from droneswarm.fusion.kernels import estimates3

        p_all, x_all, ok_all, finite, covs, y_mats = estimates3(
            np.ascontiguousarray(sums[0]), np.ascontiguousarray(sums[1]),
            np.ascontiguousarray(sums[2], dtype=np.int64))
    else:
        p_all, x_all, ok_all = fused_fast(sums)
        covs = symops.unpack(p_all)
        y_mats = symops.unpack(sums[0])
        finite = (np.isfinite(p_all).all(axis=0) & np.isfinite(x_all).all(axis=0)
                  & np.isfinite(sums[0]).all(axis=0) & np.isfinite(sums[1]).all(axis=0))
    starts = r0
    out: list[KeyEval] = []
    for s, (key, _rows, excl, n_eq) in enumerate(keys):
        a, b = int(starts[s]), int(starts[s] + sizes[s])
        st = status[a:b].copy() if nseg > 1 else status
        counts = per[s, :4].tolist() if per is not None and not pending[s] else None
        t_max = int(t_max_all[s]) if t_max_all[s] > INT64_MIN else 0
        est: tuple[np.ndarray, ...] | None = None
        note = ""
        rule: Rule = "information-sum"
        if ok_all[s]:
            est = (x_all[:, s].copy(), covs[s], y_mats[s], sums[1][:, s].copy())
        if pending[s]:
            est, rule, t_max = _fold_ci(store, idx[a:b], st, est, t_max, thr, config)
            if est is not None and not all(np.isfinite(x).all() for x in est):
                est, note = None, "the fused estimate is not finite (it overflows)"
        elif est is not None and not finite[s]:
            est, note = None, "the fused estimate is not finite (it overflows)"
        if est is None and not note:
            note = ("every contribution is quarantined" if all_q[s]
                    else "no contribution passed the gate")
        bsl = slice(int(b_starts[s]), int(b_ends[s]))
        out.append(KeyEval(key, excl, idx[a:b], st, est, rule,  # type: ignore[arg-type]
                           conflicts.get(s), blk_src[bsl], ev[bsl], t_max, n_eq, note,
                           counts=counts))
    return out


def finish_reference(rows: Rows, active: np.ndarray, excluded: np.ndarray, corr: np.ndarray,
                     minor_c: np.ndarray, counted: np.ndarray, v: Verdict, thr_e: float,
                     thr_b: float) -> tuple[np.ndarray, ...]:
    """Row statuses (m,) and per block the counts (B, 6: tested, rejected, accepted,
    conflicting, minority, present) and the evidence block test (d2 (B,), tested (B,)).
    Numpy, any dimension; kernels.finish3 is the compiled d = 3 twin."""
    blk, nb = rows.blk, rows.nblk
    status = np.where(active, ACCEPTED, REJECTED).astype(np.int8)
    status[minor_c & ~excluded & ~corr] = CONFLICTING
    status[excluded] = QUARANTINED
    status[corr] = PENDING
    cand = counted & (active | (excluded & (v.d2 <= thr_e))) & ~minor_c
    d2b, tested_b, _cnt = block_test_reference(rows, cand, v)
    blk_fail = tested_b & (d2b > thr_b)
    tested_e = counted & v.tested & ~minor_c
    rejected_e = tested_e & ((v.d2 > thr_e) | blk_fail[blk] | (~excluded & ~active))
    accepted_e = counted & ~minor_c & ~rejected_e
    cnts = np.zeros((nb, 6), dtype=np.int64)
    cnts[:, 0] = np.bincount(blk, weights=tested_e, minlength=nb)
    cnts[:, 1] = np.bincount(blk, weights=rejected_e, minlength=nb)
    cnts[:, 2] = np.bincount(blk, weights=accepted_e, minlength=nb)
    cnts[:, 3] = np.bincount(blk, weights=minor_c & counted, minlength=nb)
    act_b = np.bincount(blk, weights=active, minlength=nb) > 0
    cnts[:, 4] = (cnts[:, 3] > 0) & ~act_b
    cnts[:, 5] = np.bincount(blk, weights=counted, minlength=nb) > 0
    return status, cnts, d2b, tested_b


def _excluded_blocks(keys: Sequence[tuple[Hashable, np.ndarray, frozenset[int], int]],
                     blk_seg: np.ndarray, blk_src: np.ndarray) -> np.ndarray:
    """(B,) whether each block's source is excluded on its key."""
    union: frozenset[int] = frozenset().union(*(x[2] for x in keys))
    if not union:
        return np.zeros(blk_seg.shape[0], dtype=bool)
    out = np.isin(blk_src, np.fromiter(union, dtype=np.int64))
    # One quarantine set for the whole batch (the usual case): a source excluded
    # somewhere is excluded everywhere it appears. Otherwise, key by key.
    mixed = np.array([bool(union - x[2]) for x in keys])
    if mixed.any():
        for b in np.flatnonzero(out & mixed[blk_seg]).tolist():
            out[b] = int(blk_src[b]) in keys[int(blk_seg[b])][2]
    return out


def _fold_ci(store: Store, rows: np.ndarray, status: np.ndarray,
             est: tuple[np.ndarray, ...] | None, t_max: int, thr: float, config: FusionConfig,
             ) -> tuple[tuple[np.ndarray, ...] | None, Rule, int]:
    """Correlated contributions: each gated against the running estimate and fused by
    covariance intersection, in canonical order. Updates status in place."""
    have = est is not None
    mean, cov = (est[0], est[1]) if est is not None else (np.zeros(0), np.zeros(0))
    rule: Rule = "information-sum"
    for j in np.flatnonzero(status == PENDING).tolist():
        r = int(rows[j])
        xc = store.xv[:, r].copy()
        pc = symops.unpack(store.pp[:, r: r + 1])[0]
        ok = True
        if not have:
            mean, cov, have = xc, pc, True
        else:
            diff = xc - mean
            ok = float(diff @ np.linalg.solve(cov + pc, diff)) <= thr
            if ok:
                res = covariance_intersection([(mean, cov), (xc, pc)],
                                              criterion=config.ci_criterion)
                mean, cov = res.mean, res.cov
                rule = "covariance-intersection"
        status[j] = ACCEPTED if ok else REJECTED
        if ok:
            t_max = max(t_max, int(store.time_us[r]))
    if not have:
        return None, rule, t_max
    if rule == "information-sum" and est is not None:
        return est, rule, t_max
    y_mat = np.linalg.inv(cov)
    y_mat = (y_mat + y_mat.T) / 2.0
    return (mean, cov, y_mat, y_mat @ mean), rule, t_max


def _conflicts(rows: Rows, rest: np.ndarray, active: np.ndarray, sums: tuple[np.ndarray, ...],
               excluded: np.ndarray, cfg: FusionConfig, d: int, store: Store,
               idx: np.ndarray, names: Sequence[Source], rank: np.ndarray,
               ) -> tuple[np.ndarray, dict[int, ConflictReport], np.ndarray | None]:
    """Gate the rows left out again, per key. A second cluster far from the first that is
    better supported (more sources, then more rows) and has no quarantined source wins;
    one about as well supported is a conflict (reported, not averaged). Returns the rows
    of the minority cluster (m,), the reports per segment, and the new accepted set if a
    second cluster won somewhere (else None)."""
    minor = np.zeros(rows.m, dtype=bool)
    if not rest.any():
        return minor, {}, None
    nseg, nb = rows.nseg, rows.nblk
    n1 = sums[2]
    n_rest = np.bincount(rows.seg, weights=rest, minlength=nseg)
    if not (n_rest >= cfg.conflict_min_fraction * n1).any():
        return minor, {}, None
    s1 = np.bincount(rows.blk_seg, weights=np.bincount(rows.blk, weights=active,
                                                       minlength=nb) > 0, minlength=nseg)
    s_rest = np.bincount(rows.blk_seg, weights=np.bincount(rows.blk, weights=rest,
                                                           minlength=nb) > 0, minlength=nseg)
    need = (n_rest > 0) & (n_rest >= cfg.conflict_min_fraction * n1) & (
        (s_rest >= cfg.conflict_min_sources) | (s_rest >= s1))
    ri = np.flatnonzero(rest & need[rows.seg])
    if ri.size == 0:
        return minor, {}, None
    sub = rows.take(ri)
    res2 = gate(sub, np.ones(ri.size, dtype=bool), d, cfg.fuse_confidence, cfg.gate_max_steps,
                cfg.gate_block_confidence)
    second = np.zeros(rows.m, dtype=bool)
    second[ri[res2.active]] = True
    n2 = res2.sums[2]
    s2 = np.bincount(rows.blk_seg, weights=np.bincount(rows.blk, weights=second,
                                                       minlength=nb) > 0, minlength=nseg)
    p1, x1, ok1 = fused_fast(sums)  # type: ignore[arg-type]
    p2, x2, ok2 = fused_fast(res2.sums)
    dist, ok_s = symops.quad_inv(p1 + p2, x1 - x2)
    bound = chi2_bound(cfg.gate_confidence, d)
    apart = ok1 & ok2 & ok_s & (dist > bound)
    if not apart.any():
        return minor, {}, None
    q2 = np.bincount(rows.seg, weights=second & excluded, minlength=nseg) > 0
    swap = apart & ~q2 & ((s2 > s1) | ((s2 == s1) & (n2 > n1)))
    major_n, minor_n = np.where(swap, n2, n1), np.where(swap, n1, n2)
    major_s, minor_s = np.where(swap, s2, s1), np.where(swap, s1, s2)
    conflict = apart & (minor_n >= cfg.conflict_min_fraction * major_n) & (
        (minor_s >= cfg.conflict_min_sources) | (minor_s >= major_s))
    sw = swap[rows.seg]
    a_rows, b_rows = active & apart[rows.seg], second & apart[rows.seg]
    minor = np.where(sw, a_rows, b_rows)
    new_active = None
    if swap.any():
        new_active = np.where(sw, second, active)
    out: dict[int, ConflictReport] = {}
    for s in np.flatnonzero(conflict).tolist():
        in_s = rows.seg == s
        ca = _cluster(x1[:, s], p1[:, s], np.flatnonzero(a_rows & in_s), store, idx, names,
                      rank)
        cb = _cluster(x2[:, s], p2[:, s], np.flatnonzero(b_rows & in_s), store, idx, names,
                      rank)
        if swap[s]:
            ca, cb = cb, ca
        out[s] = ConflictReport((ca, cb), float(dist[s]), bound)
    return minor, out, new_active


def _cluster(x: np.ndarray, p: np.ndarray, pos: np.ndarray, store: Store, idx: np.ndarray,
             names: Sequence[Source], rank: np.ndarray) -> Cluster:
    rows = idx[pos]
    codes = sorted(set(store.src[rows].tolist()), key=lambda c: int(rank[c]))
    ids = tuple((names[c], q) for c, q in
                zip(store.src[rows].tolist(), store.seq[rows].tolist(), strict=True))
    return Cluster(np.array(x), symops.unpack(p[:, None])[0], int(rows.size),
                   tuple(names[c] for c in codes), ids)
