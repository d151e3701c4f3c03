"""Trust: per-source evidence from the gate, and the quarantine decision.

The evidence is round 0 of the gate (every source included). A source is quarantined when,
on some prefix of its seqs after its last clearance, at least quarantine_min_count of its
gated contributions were rejected and the rejected share reached quarantine_rejection_rate.
Prefixes by seq make the flag sticky (later good data does not clear it; only
Ledger.clear_quarantine does) and keep it a function of the set.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.store import ACCEPTED, CONFLICTING, REJECTED, Store


def trust_counts(stores: Sequence[Store], n_src: int) -> np.ndarray:
    """(3, n_src): accepted, rejected, conflicting contributions per source code."""
    counts = np.zeros((3, n_src), dtype=np.int64)
    for st in stores:
        n = st.n
        for i, code in enumerate((ACCEPTED, REJECTED, CONFLICTING)):
            m = st.live[:n] & (st.status0[:n] == code)
            counts[i] += np.bincount(st.src[:n][m], minlength=n_src)
    return counts


def quarantine(stores: Sequence[Store], cleared: np.ndarray, cfg: FusionConfig,
               ) -> tuple[frozenset[int], dict[int, str]]:
    """Quarantined source codes and the evidence for each. cleared: (n_src,) seq."""
    out: dict[int, str] = {}
    if len(stores) == 1:
        # One compiled pass in store order; a source whose seqs did not arrive in order
        # (store order is not seq order) takes the sorting path.
        out, todo = quarantine_in_order(stores[0], cleared, cfg)
    else:
        n_src = cleared.shape[0]
        rej = np.zeros(n_src)
        for st in stores:
            n = st.n
            counted = st.live[:n] & (st.seq[:n] > cleared[st.src[:n]])
            rej += np.bincount(st.src[:n], weights=counted & (st.status0[:n] == REJECTED),
                               minlength=n_src)
        todo = np.flatnonzero(rej >= cfg.quarantine_min_count).tolist()
    for c in todo:
        found = quarantine_sorted(stores, c, int(cleared[c]), cfg)
        if found is not None:
            out[c] = found
    return frozenset(out), out


def quarantine_in_order(st: Store, cleared: np.ndarray, cfg: FusionConfig,
                        ) -> tuple[dict[int, str], list[int]]:
    """The prefix test in one pass over one store: (evidence per quarantined source, the
    candidate sources whose seqs are out of store order, left to quarantine_sorted)."""
    from droneswarm.fusion import kernels

    n = st.n
    in_order, crossed, at_t, at_r, at_seq, total, rej = kernels.rejection_scan(
        st.src[:n], st.seq[:n], st.live[:n], st.status0[:n], cleared, cleared.shape[0],
        ACCEPTED, REJECTED, cfg.quarantine_min_count, float(cfg.quarantine_rejection_rate))
    out: dict[int, str] = {}
    todo: list[int] = []
    for c in np.flatnonzero(rej >= cfg.quarantine_min_count).tolist():
        if not in_order[c]:
            todo.append(c)
        elif crossed[c]:
            out[c] = _evidence(int(at_r[c]), int(at_t[c]), int(cleared[c]), int(at_seq[c]),
                               int(rej[c]), int(total[c]), cfg)
    return out, todo


def quarantine_sorted(stores: Sequence[Store], c: int, cleared: int, cfg: FusionConfig,
                      ) -> str | None:
    """The prefix test for source code c with its rows sorted by seq: evidence or None."""
    seqs, bad = [], []
    for st in stores:
        n = st.n
        m = st.live[:n] & (st.src[:n] == c) & (st.seq[:n] > cleared)
        m &= (st.status0[:n] == REJECTED) | (st.status0[:n] == ACCEPTED)
        seqs.append(st.seq[:n][m])
        bad.append(st.status0[:n][m] == REJECTED)
    sq, bd = np.concatenate(seqs), np.concatenate(bad)
    order = np.argsort(sq, kind="stable")
    r = np.cumsum(bd[order])
    t = np.arange(1, sq.size + 1)
    hit = np.flatnonzero((r >= cfg.quarantine_min_count)
                         & (r >= cfg.quarantine_rejection_rate * t))
    if not hit.size:
        return None
    k = int(hit[0])
    return _evidence(int(r[k]), k + 1, cleared, int(sq[order][k]), int(r[-1]), int(sq.size),
                     cfg)


def _evidence(n_bad: int, n_first: int, after: int, at_seq: int, bad_total: int,
              total: int, cfg: FusionConfig) -> str:
    return (f"quarantined: {n_bad} of the first {n_first} gated contributions after "
            f"seq {after} were rejected by the chi-squared gate "
            f"(>= {cfg.quarantine_rejection_rate:.0%} with >= "
            f"{cfg.quarantine_min_count} rejections), crossing at seq "
            f"{at_seq}; overall {bad_total} of {total} rejected")
