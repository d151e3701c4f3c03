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
    n_src = cleared.shape[0]
    rej = np.zeros(n_src)
    for st in stores:
        n = st.n
        counted = st.live[:n] & (st.seq[:n] > cleared[st.src[:n]])
        rej += np.bincount(st.src[:n], weights=counted & (st.status0[:n] == REJECTED),
                           minlength=n_src)
    out: set[int] = set()
    evidence: dict[int, str] = {}
    for c in np.flatnonzero(rej >= cfg.quarantine_min_count).tolist():
        seqs, bad = [], []
        for st in stores:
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
            evidence[c] = (
                f"quarantined: {int(r[k])} of the first {k + 1} gated contributions after "
                f"seq {int(cleared[c])} were rejected by the chi-squared gate "
                f"(>= {cfg.quarantine_rejection_rate:.0%} with >= "
                f"{cfg.quarantine_min_count} rejections), crossing at seq "
                f"{int(sq[order][k])}; overall {int(r[-1])} of {sq.size} rejected")
    return frozenset(out), evidence
