"""compare_logs(): are two logs' outputs bit-identical? (a live run and its replay)

The JSON channels carry floats as their shortest round-trip repr, so two runs that
computed the same doubles wrote the same bytes. The comparison is of the messages' bytes
and log times, topic by topic (default: the world model); on a difference it names the
message and the first differing field, so a failing replay test says what diverged.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from droneswarm.logs.reader import FlightLog
from droneswarm.logs.schemas import TOPIC_WORLD

DEFAULT_TOPICS = (TOPIC_WORLD,)


@dataclass
class LogComparison:
    topics: tuple[str, ...]
    counts: dict[str, tuple[int, int]] = field(default_factory=dict)  # topic -> (a, b)
    differences: list[str] = field(default_factory=list)  # the first one per topic

    @property
    def equal(self) -> bool:
        return not self.differences

    def __str__(self) -> str:
        counts = ", ".join(f"{t}: {a} vs {b}" for t, (a, b) in self.counts.items())
        if self.equal:
            return f"identical ({counts})"
        return "\n".join([f"DIFFERENT ({counts})", *self.differences])


def compare_logs(a: Path | str, b: Path | str,
                 topics: Sequence[str] = DEFAULT_TOPICS) -> LogComparison:
    """Compare the messages on `topics` of logs a and b: same count, log times, bytes."""
    out = LogComparison(tuple(topics))
    with FlightLog(a) as la, FlightLog(b) as lb:
        for topic in topics:
            ma = [(m.log_time_ns, m.data) for m in la.messages([topic])]
            mb = [(m.log_time_ns, m.data) for m in lb.messages([topic])]
            out.counts[topic] = (len(ma), len(mb))
            for i, (x, y) in enumerate(zip(ma, mb, strict=False)):
                if x != y:
                    where = first_difference(json.loads(x[1]), json.loads(y[1]), "") or "log time"
                    out.differences.append(f"{topic} message #{i} (t={x[0] // 1000} us vs "
                                           f"{y[0] // 1000} us): {where}")
                    break
            else:
                if len(ma) != len(mb):
                    out.differences.append(f"{topic}: {len(ma)} messages vs {len(mb)}")
    return out


def first_difference(x: Any, y: Any, path: str) -> str | None:
    """The path and values of the first difference of two JSON documents, or None."""
    if isinstance(x, dict) and isinstance(y, dict):
        for k in sorted(set(x) | set(y)):
            if k not in x or k not in y:
                return f"{path}.{k}: only in {'b' if k not in x else 'a'}"
            d = first_difference(x[k], y[k], f"{path}.{k}")
            if d:
                return d
        return None
    if isinstance(x, list) and isinstance(y, list):
        if len(x) != len(y):
            return f"{path}: length {len(x)} vs {len(y)}"
        for i, (u, v) in enumerate(zip(x, y, strict=True)):
            d = first_difference(u, v, f"{path}[{i}]")
            if d:
                return d
        return None
    if type(x) is not type(y) or repr(x) != repr(y):
        return f"{path or 'value'}: {x!r} vs {y!r}"
    return None
