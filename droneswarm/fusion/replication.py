"""Replication: a ledger's summary, and the versions another replica lacks.

What is replicated is the set of (id, content) versions held (equivocated ids keep their
two smallest digests, see ledger.py) plus the quarantine clearances. A summary lists per
source the seqs held and a digest per version; `missing_from` sends every version the
other does not list. The union is commutative, associative and idempotent whatever the
multiset of versions each replica saw, so any merge order converges to the same set.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from droneswarm.fusion import symops
from droneswarm.fusion.coding import source_sort_key
from droneswarm.fusion.contribution import Contribution, Source
from droneswarm.fusion.store import Store
from droneswarm.fusion.summary import LedgerSummary, SourceSummary


@dataclass
class Held:
    """Every held version, sorted by (source code, seq, digest): dim, row, src, seq,
    digest, all (n,)."""

    dim: np.ndarray
    row: np.ndarray
    src: np.ndarray
    seq: np.ndarray
    digest: np.ndarray


def held_rows(stores: Mapping[int, Store]) -> Held:
    parts = []
    for d, st in stores.items():
        r = np.flatnonzero(st.held[: st.n])
        parts.append((np.full(r.size, d, dtype=np.int64), r, st.src[r], st.seq[r],
                      st.digest[r]))
    if not parts:
        z = np.zeros(0, dtype=np.int64)
        return Held(z, z, z, z, np.zeros(0, dtype=np.uint64))
    cols = [np.concatenate(c) for c in zip(*parts, strict=True)]
    o = np.lexsort((cols[4], cols[3], cols[2]))
    return Held(*(c[o] for c in cols))


def _runs(codes: np.ndarray) -> list[tuple[int, int]]:
    cuts = np.flatnonzero(np.diff(codes)) + 1
    return list(zip(np.r_[0, cuts].tolist(), np.r_[cuts, codes.size].tolist(), strict=True))


def summarize(held: Held, names: Sequence[Source], cleared: Mapping[Source, int],
              ) -> LedgerSummary:
    """Per source: seqs held, the smallest digest of each, the other versions as extras."""
    per: dict[Source, SourceSummary] = {}
    if held.src.size:
        for a, b in _runs(held.src):
            seq, dig = held.seq[a:b], held.digest[a:b]
            first = np.r_[True, seq[1:] != seq[:-1]]
            extra = tuple((int(q), int(g)) for q, g in zip(seq[~first].tolist(),
                                                           dig[~first].tolist(), strict=True))
            per[names[int(held.src[a])]] = SourceSummary.of(seq[first], dig[first], extra)
    ordered = dict(sorted(per.items(), key=lambda t: source_sort_key(t[0])))
    return LedgerSummary(ordered, dict(cleared))


def missing_from(held: Held, stores: Mapping[int, Store], names: Sequence[Source],
                 keys: Sequence[Hashable], summary: LedgerSummary) -> list[Contribution]:
    """The versions held here that `summary` does not list, in canonical order."""
    want = np.ones(held.src.size, dtype=bool)
    if held.src.size:
        for a, b in _runs(held.src):
            other = summary.sources.get(names[int(held.src[a])])
            if other is not None:
                want[a:b] = ~other.versions(held.seq[a:b], held.digest[a:b])
    out: list[tuple[tuple[object, ...], Contribution]] = []
    sel = np.flatnonzero(want)
    for d in np.unique(held.dim[sel]).tolist():
        st = stores[d]
        pick = sel[held.dim[sel] == d]
        rows = held.row[pick]
        full = symops.unpack(st.yp[:, rows])
        for j, r in enumerate(rows.tolist()):
            src = names[int(st.src[r])]
            c = Contribution.from_information(
                src, int(st.seq[r]), int(st.time_us[r]), keys[int(st.keyc[r])], full[j],
                st.yv[:, r].copy(), correlated=bool(st.corr[r]))
            out.append(((source_sort_key(src), int(st.seq[r]), int(st.digest[r])), c))
    out.sort(key=lambda t: t[0])
    return [c for _k, c in out]
