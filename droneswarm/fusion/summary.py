"""What a ledger holds, compactly: per source the highest contiguous seq and the holes.

Two replicas swap summaries, then each sends only the contributions the other lacks
(`Ledger.missing_from`). A summary also carries the quarantine clearances, which are
replicated state too. `to_bytes` / `from_bytes` give the size that crosses a link.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from droneswarm.fusion.contribution import Source
from droneswarm.fusion.errors import FusionError


@dataclass(frozen=True)
class SourceSummary:
    """Seqs held from one source: 0..contiguous_through, then max_seq minus the holes.

    contiguous_through is -1 when seq 0 is missing; holes are inclusive (lo, hi) ranges
    strictly between contiguous_through and max_seq.
    """

    contiguous_through: int
    max_seq: int
    holes: tuple[tuple[int, int], ...] = ()

    @property
    def n_missing(self) -> int:
        """Seqs below max_seq that are not held (gaps)."""
        return sum(hi - lo + 1 for lo, hi in self.holes)

    def holds(self, seq: np.ndarray) -> np.ndarray:
        """(n,) bool: which of these seqs are held."""
        held = seq <= self.max_seq
        for lo, hi in self.holes:
            held &= ~((seq >= lo) & (seq <= hi))
        return held

    @classmethod
    def of(cls, seqs: np.ndarray) -> SourceSummary:
        """From the sorted unique seqs held."""
        s = np.asarray(seqs, dtype=np.int64)
        gaps = np.flatnonzero(np.diff(np.r_[-1, s]) > 1)
        holes = []
        prev = np.r_[-1, s]
        for g in gaps.tolist():
            holes.append((int(prev[g]) + 1, int(s[g]) - 1))
        if holes and holes[0][0] == 0:
            contiguous = -1
        else:
            contiguous = int(s[gaps[0] - 1]) if gaps.size else int(s[-1])
        return cls(contiguous, int(s[-1]), tuple(holes))


@dataclass(frozen=True)
class LedgerSummary:
    """Per source what is held, plus quarantine clearances (source -> cleared through seq)."""

    sources: Mapping[Source, SourceSummary] = field(default_factory=dict)
    cleared: Mapping[Source, int] = field(default_factory=dict)

    def to_bytes(self) -> bytes:
        def tag(s: Source) -> list[object]:
            return ["i", s] if isinstance(s, int) else ["s", s]

        doc = {
            "sources": [[tag(s), v.contiguous_through, v.max_seq, [list(h) for h in v.holes]]
                        for s, v in self.sources.items()],
            "cleared": [[tag(s), c] for s, c in self.cleared.items()],
        }
        return json.dumps(doc, separators=(",", ":")).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> LedgerSummary:
        try:
            doc = json.loads(data)

            def untag(t: list[object]) -> Source:
                v = t[1]
                if t[0] == "i" and isinstance(v, int):
                    return v
                if t[0] == "s" and isinstance(v, str):
                    return v
                raise ValueError(f"bad source tag {t!r}")

            sources = {
                untag(t): SourceSummary(int(ct), int(mx), tuple((int(a), int(b)) for a, b in hs))
                for t, ct, mx, hs in doc["sources"]
            }
            cleared = {untag(t): int(c) for t, c in doc["cleared"]}
        except (ValueError, KeyError, TypeError, IndexError) as exc:
            raise FusionError(f"ledger summary bytes are malformed: {exc}") from exc
        return cls(sources, cleared)
