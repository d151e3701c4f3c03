"""Holdings: what a ledger holds, and how a checked batch gets in.

The stores (one per dimension), the keys and their rows, the id index, the versions of
equivocated ids and the per-source counts the trust tests need. `insert` deduplicates by
(source, seq), files new rows under their keys (marking them dirty) and turns a second
content for an id into an equivocation: every version leaves the fusion, the two
smallest digests stay held (so replicas converge on the same versions), the source is
charged. Rows of a batch over many keys are grouped under their keys lazily (`flush`,
before the next query), once for all the batches since the last query. Nothing here
evaluates; the ledger does that from the dirty keys.
"""

from __future__ import annotations

from collections.abc import Hashable
from itertools import repeat
from typing import Any

import numpy as np

from droneswarm.fusion.coding import SourceCoding, key_digest
from droneswarm.fusion.ids import IdIndex
from droneswarm.fusion.keys import KeyRows
from droneswarm.fusion.store import Store
from droneswarm.fusion.validate import Batch

SHIFT = 40  # composite id = source code << 40 | seq; a location = dim << 40 | row
LOW = (1 << SHIFT) - 1
ACC, DUP, EQV, INV = 0, 1, 2, 3  # a row's outcome


def _distinct(comp: np.ndarray) -> bool:
    """No value twice in comp (m,)."""
    c = np.sort(comp)
    return bool((c[1:] != c[:-1]).all())


class Holdings:
    """Stores, keys, ids and versions of one ledger."""

    def __init__(self) -> None:
        self.src = SourceCoding()
        self.stores: dict[int, Store] = {}
        self.keys: dict[Hashable, KeyRows] = {}
        self.codes_of_keys: dict[Hashable, int] = {}
        self.key_list: list[KeyRows] = []
        self.key_digest = np.zeros(16, dtype=np.uint64)
        self.sorted_keys: list[Hashable] | None = None
        self.where = IdIndex()
        self.versions: dict[int, list[tuple[int, int, int]]] = {}  # cid -> (d, row, digest)
        self.equivocated = np.zeros(0, dtype=np.int64)  # per source code
        self.n_ids = np.zeros(0, dtype=np.int64)  # distinct ids held, per source code
        self.dirty: set[int] = set()  # key codes touched since the last evaluation
        self._unfiled: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # see flush
        self.n_duplicates = 0
        self.n_equivocations = 0

    def dim_of(self, key: Hashable) -> int | None:
        ks = self.keys.get(key)
        return ks.d if ks is not None else None

    def records(self, d: int, yp: np.ndarray, yv: np.ndarray) -> np.ndarray:
        return self.store(d).records(yp, yv)

    def store(self, d: int) -> Store:
        st = self.stores.get(d)
        if st is None:
            st = self.stores[d] = Store(d)
        return st

    def key_code(self, key: Hashable, d: int) -> int:
        ks = self.keys.get(key)
        if ks is None:
            ks = KeyRows(key, len(self.key_list), d)
            self.keys[key] = ks
            self.codes_of_keys[key] = ks.code
            self.key_list.append(ks)
            if ks.code >= self.key_digest.size:
                grown = np.zeros(2 * self.key_digest.size, dtype=np.uint64)
                grown[: self.key_digest.size] = self.key_digest
                self.key_digest = grown
            self.key_digest[ks.code] = key_digest(key)
            self.sorted_keys = None
        return ks.code

    def insert(self, b: Batch) -> np.ndarray:
        """Store one checked batch, dedup by id, detect equivocations. Status code per row."""
        m = int(b.seq.shape[0])
        codes = (self.src.int_codes(b.sources) if isinstance(b.sources, np.ndarray)
                 else self.src.codes(b.sources))
        self._grow_sources()
        kcodes = np.fromiter(map(self.codes_of_keys.get, b.keys, repeat(-1)), dtype=np.int64,
                             count=m)
        if (kcodes < 0).any():  # new keys, coded in order of first appearance
            for key in dict.fromkeys(b.keys[j] for j in np.flatnonzero(kcodes < 0).tolist()):
                self.key_code(key, b.d)
            kcodes = np.fromiter(map(self.codes_of_keys.__getitem__, b.keys), dtype=np.int64,
                                 count=m)
        store = self.store(b.d)
        digest = store.digests(b.rec, b.t_us, b.corr, self.key_digest[kcodes])
        comp = (codes << SHIFT) | b.seq
        status = np.zeros(m, dtype=np.int8)
        loc = self.where.lookup(comp)
        if m == 1:
            fresh = loc < 0
            slow = np.zeros(0, dtype=np.int64) if fresh[0] else np.zeros(1, dtype=np.int64)
        elif _distinct(comp):  # the usual batch: no id twice, so nothing to pair up
            fresh = loc < 0
            slow = np.flatnonzero(~fresh)
        else:
            o = np.lexsort((digest, comp))
            c_s, g_s = comp[o], digest[o]
            new_comp = np.r_[True, c_s[1:] != c_s[:-1]]
            new_pair = new_comp | np.r_[True, g_s[1:] != g_s[:-1]]
            n_pairs = np.add.reduceat(new_pair.astype(np.int64), np.flatnonzero(new_comp))
            multi = np.zeros(m, dtype=bool)
            multi[o] = np.repeat(n_pairs > 1, np.diff(np.r_[np.flatnonzero(new_comp), m]))
            first = np.zeros(m, dtype=bool)
            first[o[new_pair]] = True
            fresh = first & (loc < 0) & ~multi
            dup_in_batch = ~first & ~multi & (loc < 0)
            status[dup_in_batch] = DUP
            self.n_duplicates += int(dup_in_batch.sum())
            slow = np.flatnonzero((loc >= 0) | multi)
        if fresh.any():
            sel: Any = slice(None) if fresh.all() else np.flatnonzero(fresh)
            rows = store.append(codes[sel], b.seq[sel], b.t_us[sel], kcodes[sel], b.corr[sel],
                                b.rec[sel], b.derived, digest[sel])
            self.where.add(comp[sel], (b.d << SHIFT) | rows)
            self.n_ids += np.bincount(codes[sel], minlength=self.n_ids.size)
            self._file_rows(kcodes[sel], codes[sel], rows, b.d)
        if slow.size:
            self._slow(b, store, slow, comp, codes, kcodes, digest, loc, status)
        return status

    def _slow(self, b: Batch, store: Store, slow: np.ndarray, comp: np.ndarray,
              codes: np.ndarray, kcodes: np.ndarray, digest: np.ndarray, loc: np.ndarray,
              status: np.ndarray) -> None:
        """Ids already held, or sent with several contents in the batch: duplicates and
        equivocations, one id at a time."""
        by_id: dict[int, list[int]] = {}
        for j in slow.tolist():
            by_id.setdefault(int(comp[j]), []).append(j)
        for cid, js in by_id.items():
            versions = list(self.versions.get(cid, ()))
            where = int(self.where.lookup(np.array([cid], dtype=np.int64))[0])
            if where >= 0 and not versions:
                d0, r0 = where >> SHIFT, where & LOW
                versions = [(d0, r0, int(self.stores[d0].digest[r0]))]
            known = {g for _d, _r, g in versions}
            fresh_j: dict[int, int] = {}
            for j in js:
                g = int(digest[j])
                if g in known or g in fresh_j:
                    status[j] = DUP
                    self.n_duplicates += 1
                else:
                    fresh_j[g] = j
            if not fresh_j:
                continue
            if not versions and len(fresh_j) == 1:  # a new id after all
                j = next(iter(fresh_j.values()))
                self._append_one(b, store, j, codes, kcodes, digest, comp, True)
                continue
            for j in fresh_j.values():
                status[j] = EQV
            self.n_equivocations += len(fresh_j)
            was = cid in self.versions or len(versions) > 1
            olds = [(g, v) for v in versions for g in [v[2]]]
            alls = sorted([(g, -1) for g, _v in olds] + [(g, j) for g, j in fresh_j.items()])
            by_g = dict(olds)
            kept: list[tuple[int, int, int]] = []
            for rank_i, (g, j) in enumerate(alls):
                if j < 0:
                    d0, r0, _g = by_g[g]
                    st0 = self.stores[d0]
                    st0.live[r0] = False
                    self.dirty.add(int(st0.keyc[r0]))
                    self.key_list[int(st0.keyc[r0])].changed(int(st0.src[r0]))
                    if rank_i < 2:
                        kept.append((d0, r0, g))
                    else:
                        st0.held[r0] = False
                elif rank_i < 2:
                    r = self._append_one(b, store, j, codes, kcodes, digest, comp, False)
                    kept.append((b.d, r, g))
            self.versions[cid] = kept
            if not was:
                self.equivocated[cid >> SHIFT] += 1
            first = kept[0]
            loc_new = (first[0] << SHIFT) | first[1]
            if where < 0:
                self.where.add(np.array([cid], dtype=np.int64),
                                np.array([loc_new], dtype=np.int64))
                self.n_ids[cid >> SHIFT] += 1
            elif where != loc_new:
                self.where.set(cid, loc_new)

    def _append_one(self, b: Batch, store: Store, j: int, codes: np.ndarray,
                    kcodes: np.ndarray, digest: np.ndarray, comp: np.ndarray, live: bool,
                    ) -> int:
        sl = slice(j, j + 1)
        row = store.append(codes[sl], b.seq[sl], b.t_us[sl], kcodes[sl], b.corr[sl],
                           b.rec[sl], b.derived, digest[sl], live)
        if live:
            self.where.add(comp[sl], (b.d << SHIFT) | row)
            self.n_ids[codes[j]] += 1
        self._file_rows(kcodes[sl], codes[sl], row, b.d)
        if not live:
            self.key_list[int(kcodes[j])].changed(int(codes[j]))
        return int(row[0])

    def _file_rows(self, kcodes: np.ndarray, codes: np.ndarray, rows: np.ndarray,
                   d: int) -> None:
        """Hand new rows to their keys and mark the keys dirty; rows of a batch over many
        keys wait for `flush` (one grouping for all the batches added before a query)."""
        if kcodes.size == 1 or (kcodes[0] == kcodes).all():
            ks = self.key_list[int(kcodes[0])]
            ks.add(rows, np.unique(codes).tolist())
            self.dirty.add(ks.code)
        else:
            self._unfiled.append((kcodes, codes, rows))

    def flush(self) -> None:
        """File the rows `_file_rows` left waiting under their keys (call before reading
        any key's rows, sources or dirty flag)."""
        if not self._unfiled:
            return
        parts, self._unfiled = self._unfiled, []
        kcodes = np.concatenate([p[0] for p in parts])
        codes = np.concatenate([p[1] for p in parts])
        rows = np.concatenate([p[2] for p in parts])
        o = np.argsort(kcodes, kind="stable")
        kc = kcodes[o]
        ro = rows[o]
        cuts = np.flatnonzero(kc[1:] != kc[:-1]) + 1
        starts = np.r_[0, cuts]
        pairs = np.unique(kcodes * len(self.src) + codes)  # (key, source) pairs
        pk, ps = np.divmod(pairs, len(self.src))
        pcut = np.flatnonzero(pk[1:] != pk[:-1]) + 1
        ps_l = ps.tolist()
        p_at = np.r_[0, pcut, ps.size].tolist()
        keys = self.key_list
        for j, (a, z, k) in enumerate(zip(starts.tolist(), np.r_[cuts, kc.size].tolist(),
                                          kc[starts].tolist(), strict=True)):
            keys[k].add(ro[a:z], ps_l[p_at[j]: p_at[j + 1]])
        self.dirty.update(kc[starts].tolist())

    def _grow_sources(self) -> None:
        n = len(self.src)
        if self.equivocated.size < n:
            self.equivocated = np.r_[self.equivocated,
                                      np.zeros(n - self.equivocated.size, dtype=np.int64)]
            self.n_ids = np.r_[self.n_ids, np.zeros(n - self.n_ids.size, dtype=np.int64)]
