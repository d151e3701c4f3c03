"""`QGC WPL 110` waypoint files (Mission Planner / QGroundControl plain text).

A header line `QGC WPL 110`, then one tab-separated row per item:
    seq current frame command p1 p2 p3 p4 x y z autocontinue
x, y are degrees for global frames, metres for local ones, integers for
MAV_FRAME_MISSION. Row 0 is home for every reader of this format (MAVProxy `wp load`,
Mission Planner): write `wpl_rows(plan)` (= `plan.to_mission_items("ardupilot")`, home at
seq 0 whichever autopilot flies it). NaN params ("unchanged") are written as 0, as
Mission Planner and MAVProxy write them; `nan` is still read.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.missions.errors import MissionFormatError
from droneswarm.missions.formats._coords import GLOBAL_FRAMES, xy_from_file, xy_to_file
from droneswarm.missions.model import MissionPlan

HEADER = "QGC WPL 110"


def _f(v: float) -> str:
    return "0" if math.isnan(v) else format(float(v), ".9g")


def wpl_rows(plan: MissionPlan) -> list[MissionItemInt]:
    """The rows of a WPL file for `plan`: home at seq 0, then the plan's items."""
    return plan.to_mission_items("ardupilot")


def _xy(frame: int, v: int) -> str:
    w = xy_to_file(frame, v)
    return f"{w:.8f}" if frame in GLOBAL_FRAMES else (str(w) if isinstance(w, int) else _f(w))


def format_wpl(items: Sequence[MissionItemInt]) -> str:
    """The file text for rows (seq numbers as given)."""
    lines = [HEADER]
    for r in items:
        fields = [
            str(r.seq),
            str(r.current),
            str(r.frame),
            str(r.command),
            _f(r.param1),
            _f(r.param2),
            _f(r.param3),
            _f(r.param4),
            _xy(r.frame, r.x),
            _xy(r.frame, r.y),
            _f(r.z),
            str(r.autocontinue),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def write_wpl(path: str | Path, items: Sequence[MissionItemInt]) -> Path:
    p = Path(path)
    p.write_text(format_wpl(items))
    return p


def read_wpl(path: str | Path) -> list[MissionItemInt]:
    """Rows of a WPL file; MissionFormatError naming the file, line and field."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise MissionFormatError(f"{p}: cannot read: {e}") from e
    return parse_wpl(text, str(p))


def parse_wpl(text: str, name: str = "<wpl>") -> list[MissionItemInt]:
    lines = text.splitlines()
    if not lines or lines[0].strip() != HEADER:
        got = lines[0].strip() if lines else "an empty file"
        raise MissionFormatError(f"{name} line 1: expected header {HEADER!r}, got {got!r}")
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.rstrip("\r\n").split("\t")
        if len(f) == 1:
            f = line.split()
        if len(f) != 12:
            raise MissionFormatError(
                f"{name} line {n}: expected 12 tab-separated fields, got {len(f)}"
            )
        rows.append(_row(f, f"{name} line {n}"))
    for k, r in enumerate(rows):
        if r.seq != k:
            raise MissionFormatError(f"{name}: item {k}: seq is {r.seq}, expected {k}")
    return rows


_NAMES = (
    "seq",
    "current",
    "frame",
    "command",
    "param1",
    "param2",
    "param3",
    "param4",
    "x",
    "y",
    "z",
    "autocontinue",
)


def _row(f: list[str], where: str) -> MissionItemInt:
    ints: dict[str, int] = {}
    for k in (0, 1, 2, 3, 11):
        try:
            ints[_NAMES[k]] = int(f[k])
        except ValueError:
            raise MissionFormatError(f"{where}: {_NAMES[k]} {f[k]!r} is not an integer") from None
    nums: dict[str, float] = {}
    for k in range(4, 11):
        try:
            nums[_NAMES[k]] = float(f[k])
        except ValueError:
            raise MissionFormatError(f"{where}: {_NAMES[k]} {f[k]!r} is not a number") from None
    frame = ints["frame"]
    return MissionItemInt(
        seq=ints["seq"],
        frame=frame,
        command=ints["command"],
        current=ints["current"],
        autocontinue=ints["autocontinue"],
        param1=nums["param1"],
        param2=nums["param2"],
        param3=nums["param3"],
        param4=nums["param4"],
        x=xy_from_file(frame, nums["x"]),
        y=xy_from_file(frame, nums["y"]),
        z=nums["z"],
    )
