"""Compare uploaded mission rows with what a vehicle returns on download.

Upload-and-verify is: upload rows, download them back, `mission_differences(sent, got)`
must be empty. Floats are compared at float32 precision (what MISSION_ITEM_INT carries);
NaN equals NaN; `current` is ignored (vehicles set it themselves); frames 3 and 6 are
the same frame (MISSION_ITEM_INT coordinates are integers either way).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from droneswarm.mavlink.mission_items import MissionItemInt

_SAME_FRAME = {6: 3, 5: 0}  # the _INT twin -> the plain frame
_INTS = ("command", "x", "y", "autocontinue", "mission_type")
_FLOATS = ("param1", "param2", "param3", "param4", "z")


def mission_differences(
    sent: Sequence[MissionItemInt], got: Sequence[MissionItemInt], tol: float = 1e-3
) -> list[str]:
    """Human-readable differences ("item 3: z 30.0 != 31.5"); empty when they match."""
    if len(sent) != len(got):
        return [f"count: sent {len(sent)} items, vehicle has {len(got)}"]
    out: list[str] = []
    for k, (a, b) in enumerate(zip(sent, got, strict=True)):
        if _SAME_FRAME.get(a.frame, a.frame) != _SAME_FRAME.get(b.frame, b.frame):
            out.append(f"item {k}: frame {a.frame} != {b.frame}")
        for name in _INTS:
            if getattr(a, name) != getattr(b, name):
                out.append(f"item {k}: {name} {getattr(a, name)} != {getattr(b, name)}")
        for name in _FLOATS:
            va, vb = float(getattr(a, name)), float(getattr(b, name))
            if math.isnan(va) and math.isnan(vb):
                continue
            if math.isnan(va) != math.isnan(vb) or abs(va - vb) > tol * max(1.0, abs(va)):
                out.append(f"item {k}: {name} {va!r} != {vb!r}")
    return out
