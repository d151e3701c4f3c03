"""How x, y of a MISSION_ITEM_INT row read in a file: degrees, raw integers, or metres."""

from __future__ import annotations

GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})  # lat/lon frames: x, y in degE7
MISSION_FRAME = 2  # x, y are plain integers


def xy_to_file(frame: int, v: int) -> float | int:
    """Row x or y -> the number a file holds (degrees, integer, or local metres)."""
    if frame in GLOBAL_FRAMES:
        return v / 1e7
    if frame == MISSION_FRAME:
        return v
    return v / 1e4


def xy_from_file(frame: int, v: float) -> int:
    """Inverse of xy_to_file."""
    if frame in GLOBAL_FRAMES:
        return int(round(v * 1e7))
    if frame == MISSION_FRAME:
        return int(round(v))
    return int(round(v * 1e4))
