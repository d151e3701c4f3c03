"""Identity coding: sources and keys as small ints, canonical orders and stable digests.

Sources (int or str) get codes in first-seen order (local to a ledger) and a canonical
rank (ints before strs, each sorted), the order every sum runs in. Keys are canonical
values: an int, a str, or a tuple of those (nested up to KEY_DEPTH); numpy ints are
normalised to int, and bools, floats (NaN among them) and anything else are refused, so
two keys are the same key exactly when they are equal, on every replica. A key's digest
(blake2b of its repr) is the same in every process, unlike hash() of a str.
"""

from __future__ import annotations

import hashlib
from collections.abc import Hashable, Sequence

import numpy as np

from droneswarm.fusion.contribution import Source

INT_LUT = 1 << 16  # int sources below this are coded through a table
KEY_DEPTH = 4
INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1


def canonical_key(key: object, depth: int = 0) -> tuple[Hashable | None, str]:
    """(the canonical key, "") or (None, why it is refused)."""
    t = type(key)
    if t is int or t is str:
        return key, ""  # type: ignore[return-value]
    if t is tuple:
        if depth >= KEY_DEPTH:
            return None, f"nests deeper than {KEY_DEPTH} tuples"
        parts = []
        for part in key:  # type: ignore[attr-defined]
            got, why = canonical_key(part, depth + 1)
            if got is None:
                return None, why
            parts.append(got)
        return tuple(parts), ""
    if isinstance(key, np.integer) and not isinstance(key, np.bool_):
        return int(key), ""
    if isinstance(key, bool | np.bool_):
        return None, f"has a bool part {key!r} (use an int)"
    if isinstance(key, float | np.floating):
        return None, f"has a float part {key!r} (keys are ints, strs and tuples of them)"
    return None, f"has a part of type {t.__name__} (keys are ints, strs and tuples of them)"


def key_sort_key(key: Hashable) -> tuple[object, ...]:
    """Total order over canonical keys: ints, then strs, then tuples (elementwise)."""
    if type(key) is int:
        return (0, key)
    if type(key) is str:
        return (1, key)
    return (2, tuple(key_sort_key(p) for p in key))  # type: ignore[attr-defined]


def key_digest(key: Hashable) -> int:
    """A 64-bit digest of a canonical key, identical in every process."""
    return int.from_bytes(hashlib.blake2b(repr(key).encode(), digest_size=8).digest(),
                          "little")


def source_sort_key(s: Source) -> tuple[int, int, str]:
    return (0, s, "") if isinstance(s, int) else (1, 0, s)


class SourceCoding:
    """Source <-> code, canonical ranks, and a table for small int sources."""

    def __init__(self) -> None:
        self.code_of: dict[Source, int] = {}
        self.names: list[Source] = []
        self.rank = np.zeros(0, dtype=np.int64)
        self.rank_version = 0  # bumped when ranks change (a new source arrived)
        self._lut = np.full(0, -1, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.names)

    def code(self, source: Source) -> int:
        code = self.code_of.get(source)
        if code is None:
            code = len(self.names)
            self.code_of[source] = code
            self.names.append(source)
            order = sorted(range(len(self.names)), key=lambda c: source_sort_key(self.names[c]))
            rank = np.empty(len(order), dtype=np.int64)
            rank[order] = np.arange(len(order))
            self.rank = rank
            self.rank_version += 1
        return code

    def int_codes(self, values: np.ndarray) -> np.ndarray:
        """Codes of int sources (m,) int64: a table lookup for 0..65535, a sort otherwise."""
        if values.size == 0:
            return np.zeros(0, dtype=np.int64)
        lo, hi = int(values.min()), int(values.max())
        if lo < 0 or hi >= INT_LUT:
            uniq, inv = np.unique(values, return_inverse=True)
            table = np.array([self.code(int(u)) for u in uniq.tolist()], dtype=np.int64)
            return table[inv.reshape(-1)]
        if self._lut.size <= hi:
            grown = np.full(max(hi + 1, 2 * self._lut.size), -1, dtype=np.int64)
            grown[: self._lut.size] = self._lut
            self._lut = grown
        codes = self._lut[values]
        if (codes < 0).any():
            for v in np.unique(values[codes < 0]).tolist():
                self._lut[v] = self.code(v)
            codes = self._lut[values]
        return codes

    def codes(self, sources: Sequence[Source]) -> np.ndarray:
        """Codes of validated sources (ints and strs)."""
        if len(sources) == 1:
            return np.array([self.code(sources[0])], dtype=np.int64)
        if all(type(s) is int for s in sources):
            arr = np.fromiter(sources, dtype=np.int64, count=len(sources))  # type: ignore[arg-type]
            return self.int_codes(arr)
        return np.array([self.code(s) for s in sources], dtype=np.int64)
