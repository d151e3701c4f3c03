"""droneswarm.mavlink.enums: every constant equals the generated dialect's, and no module
keeps a private copy of a MAVLink constant."""

from __future__ import annotations

import re
from pathlib import Path

from droneswarm.mavlink import enums
from droneswarm.mavlink.dialect import load_dialect

ROOT = Path(__file__).resolve().parents[2]


def test_enums_match_generated_dialect() -> None:
    d = load_dialect()
    got = enums.names()
    assert len(got) > 60
    for name, value in got.items():
        assert getattr(d, name) == value, name


def test_no_copied_mavlink_constants() -> None:
    """A line `MAV_X = 3` or `..CMD.. = 22` outside enums.py is a copy that can drift."""
    pat = re.compile(r"^(MAV_[A-Z_0-9]* = |[A-Z_]*CMD[A-Z_]* = [0-9])", re.M)
    copies = []
    for sub in ("droneswarm", "sitl", "missions"):
        for p in (ROOT / sub).rglob("*.py"):
            if p.name == "enums.py" or "_generated" in p.parts:
                continue
            copies += [f"{p.relative_to(ROOT)}: {m.group(0)}" for m in pat.finditer(p.read_text())]
    assert copies == []
