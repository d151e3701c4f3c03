"""What a ledger holds, compactly: per source the seqs held (highest contiguous seq and
the holes) and a content digest per held id (8 bytes), plus the second digest of every
equivocated id.

Two replicas swap summaries, then each sends only the contributions the other lacks
(`Ledger.missing_from`): an id it does not hold, or a version (digest) of an id it holds
with other content, so replicas holding two versions of one id both end up seeing the
equivocation. A summary also carries the quarantine clearances, which are replicated
state too. `to_bytes` / `from_bytes` give the size that crosses a link.
"""

from __future__ import annotations

import base64
import binascii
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
    digests: bytes = b""  # uint64 little-endian, one per held seq in increasing order
    extra: tuple[tuple[int, int], ...] = ()  # (seq, digest) of second versions

    def seqs(self) -> np.ndarray:
        """(n,) the seqs held, increasing."""
        held = np.arange(self.max_seq + 1, dtype=np.int64)
        return held[self.holds(held)] if self.holes else held

    def versions(self, seqs: np.ndarray, digests: np.ndarray) -> np.ndarray:
        """(n,) bool: which (seq, digest) versions this summary says are held."""
        mine = self.seqs()
        dig = np.frombuffer(self.digests, dtype="<u8")
        if dig.size != mine.size:
            return self.holds(seqs) & False
        pos = np.minimum(np.searchsorted(mine, seqs), max(mine.size - 1, 0))
        out = (mine.size > 0) & (mine[pos] == seqs) & (dig[pos] == digests)
        if self.extra:
            more = {(q, g) for q, g in self.extra}
            for i in np.flatnonzero(~out).tolist():
                out[i] = (int(seqs[i]), int(digests[i])) in more
        return out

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
    def of(cls, seqs: np.ndarray, digests: np.ndarray | None = None,
           extra: tuple[tuple[int, int], ...] = ()) -> SourceSummary:
        """From the sorted unique seqs held and their (smallest) digests (n,) uint64."""
        s = np.asarray(seqs, dtype=np.int64)
        dig = b"" if digests is None else np.asarray(digests, dtype="<u8").tobytes()
        gaps = np.flatnonzero(np.diff(np.r_[-1, s]) > 1)
        holes = []
        prev = np.r_[-1, s]
        for g in gaps.tolist():
            holes.append((int(prev[g]) + 1, int(s[g]) - 1))
        if holes and holes[0][0] == 0:
            contiguous = -1
        else:
            contiguous = int(s[gaps[0] - 1]) if gaps.size else int(s[-1])
        return cls(contiguous, int(s[-1]), tuple(holes), dig, extra)


@dataclass(frozen=True)
class LedgerSummary:
    """Per source what is held, plus quarantine clearances (source -> cleared through seq)."""

    sources: Mapping[Source, SourceSummary] = field(default_factory=dict)
    cleared: Mapping[Source, int] = field(default_factory=dict)

    def to_bytes(self) -> bytes:
        def tag(s: Source) -> list[object]:
            return ["i", s] if isinstance(s, int) else ["s", s]

        doc = {
            "sources": [[tag(s), v.contiguous_through, v.max_seq, [list(h) for h in v.holes],
                         base64.b64encode(v.digests).decode(), [list(e) for e in v.extra]]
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
                untag(t): SourceSummary(int(ct), int(mx), tuple((int(a), int(b)) for a, b in hs),
                                        base64.b64decode(dg, validate=True),
                                        tuple((int(q), int(g)) for q, g in ex))
                for t, ct, mx, hs, dg, ex in doc["sources"]
            }
            cleared = {untag(t): int(c) for t, c in doc["cleared"]}
        except (ValueError, KeyError, TypeError, IndexError, binascii.Error) as exc:
            raise FusionError(f"ledger summary bytes are malformed: {exc}") from exc
        return cls(sources, cleared)
