"""The summary as text people read: compact tables, numbered notes, the verdict, the run.

One rendering for the terminal, a pipe and summary.txt: every line fits `width` columns
(100 by default) and no table cell wraps. Long cells are kept short in the table (a
quarantine reads "YES 126/147 rejected [1]") and given in full as numbered notes under
it; prose (notes, verdict, warnings) is wrapped with a hanging indent instead.
"""

from __future__ import annotations

import io
import math
import textwrap
from collections.abc import Sequence

from rich import box
from rich.console import Console
from rich.table import Table
from rich.text import Text

from droneswarm.report.summary import FlightSummary, RunInfo
from droneswarm.report.verdict import verdict

WIDTH = 100
_FRAME = {"gps": "GPS", "merged": "merged", "unaligned": "UNALIGNED"}
_RULE = {"information-sum": "sum", "covariance-intersection": "CI"}


def _table(cols: Sequence[str], left: Sequence[str] = ()) -> Table:
    """A borderless table whose cells never wrap. Titles are printed as lines of their
    own above it (a rich title longer than its table would wrap)."""
    t = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, padding=(0, 1),
              collapse_padding=True, expand=False)
    for c in cols:
        t.add_column(c, justify="left" if c in left else "right", no_wrap=True,
                     overflow="ellipsis")
    return t


def _cm(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 100:.1f}"


def _m(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"


def _row(t: Table, cells: Sequence[str]) -> None:
    t.add_row(*(Text(c) for c in cells))  # Text: no markup in data (evidence has brackets)


LANDMARKS = "landmarks (fused; sigma: 1-sigma RMS of x, y, z; rule: sum or CI; seen by: honest)"
DRONES = "drones (ATE: track RMS error vs truth; raw: odometry best-fit, merged: as placed)"
SOLO = "each honest drone alone vs the fused map, over the tags it saw (RMS vs truth)"
SWARM = "swarm"


def landmark_table(s: FlightSummary) -> Table:
    cols = ["tag", "sigma cm", "rule", "seen by", "accepted", "rejected"]
    if s.has_truth:
        cols[1:1] = ["error cm", "best own cm"]
    t = _table(cols, left=("rule", "seen by"))
    for r in s.landmarks:
        cells = [str(r.tag_id), f"{r.sigma_m * 100:.1f}", _RULE.get(r.rule, r.rule),
                 ",".join(map(str, r.seen_by)) or "-", str(r.n_accepted), str(r.n_rejected)]
        if s.has_truth:
            best = "-" if r.best_single_error_m is None else (
                f"{r.best_single_error_m * 100:.1f} (#{r.best_single_drone})")
            cells[1:1] = [_cm(r.error_m), best]
        _row(t, cells)
    return t


def drone_table(s: FlightSummary) -> tuple[Table, list[str]]:
    """The drones table and its notes (the full quarantine evidence, numbered)."""
    cols = ["drone", "frame", "link", "accepted", "rejected", "quarantined"]
    if s.has_truth:
        cols[3:3] = ["ATE raw m", "ATE merged m"]
    t = _table(cols, left=("frame", "link", "quarantined"))
    notes: list[str] = []
    for d in s.drones:
        q = d.evidence_short
        if d.faulty and d.evidence:
            notes.append(f"drone {d.sysid}: {d.evidence}")
            q += f" [{len(notes)}]"
        cells = [str(d.sysid), _FRAME[d.frame], "ok" if d.link_ok else "LOST", str(d.accepted),
                 str(d.rejected), q]
        if s.has_truth:
            cells[3:3] = [_m(d.ate_before_m), _m(d.ate_after_m)]
        _row(t, cells)
    return t, notes


def solo_table(s: FlightSummary) -> Table:
    frames = {d.sysid: d.frame for d in s.drones}
    t = _table(["drone", "frame", "tags", "alone cm", "fused cm", "fused better"],
               left=("frame", "fused better"))
    for r in s.solo:
        _row(t, [str(r.sysid), _FRAME[frames.get(r.sysid, "gps")], str(r.n_tags),
                 _cm(r.solo_rms_m), _cm(r.fused_rms_m),
                 "yes" if r.fused_rms_m < r.solo_rms_m else "NO"])
    return t


def swarm_table(s: FlightSummary) -> Table:
    t = _table(["what", "value"], left=("what",))
    for tid, e in sorted(s.target_errors_m.items()):
        _row(t, [f"target {tid} track error", f"{e:.2f} m"])
    _row(t, ["bytes shared (submaps)", f"{s.bytes_shared:,}"])
    _row(t, ["bytes raw (telemetry + detections)", f"{s.bytes_raw:,}"])
    if s.bytes_shared:
        _row(t, ["raw / shared", f"{s.bytes_raw / s.bytes_shared:.1f}x"])
    return t


def _para(text: str, width: int, first: str = "", rest: str = "    ") -> str:
    return textwrap.fill(text, width=width, initial_indent=first, subsequent_indent=rest,
                         break_on_hyphens=False, break_long_words=True)


def run_lines(run: RunInfo, width: int = WIDTH) -> list[str]:
    """Phases, warnings and the interruption, one wrapped paragraph each."""
    out = []
    for ph in run.phases:
        failed = {k: v for k, v in ph.uploads.items() if v.startswith("FAILED")}
        extra = "; " + "; ".join(f"drone {k} upload {v}" for k, v in sorted(failed.items())) \
            if failed else ""
        out.append(_para(f"{ph.name}: drones {list(ph.drones)} in {ph.wall_s:.1f} s{extra}",
                         width, "phase "))
    for w in run.warnings:
        out.append(_para(w, width, "warning: "))
    if run.interrupted:
        told = ", ".join(f"drone {s}: {w}" for s, w in sorted(run.on_exit.items()))
        out.append(_para(told or "vehicles not told anything (on_exit none)", width,
                         "INTERRUPTED: "))
    return out


def summary_text(s: FlightSummary, run: RunInfo | None = None, width: int = WIDTH) -> str:
    """The whole summary as plain text, every line at most `width` columns."""
    buf = io.StringIO()
    console = Console(file=buf, width=width, no_color=True, force_terminal=False,
                      highlight=False, emoji=False, markup=False, soft_wrap=False,
                      legacy_windows=False)
    console.print(LANDMARKS)
    console.print(landmark_table(s))
    dt, notes = drone_table(s)
    console.print()
    console.print(DRONES)
    console.print(dt)
    for i, n in enumerate(notes, 1):
        console.print(_para(n, width, f"  [{i}] ", "      "))
    if s.solo:
        console.print()
        console.print(SOLO)
        console.print(solo_table(s))
    console.print()
    console.print(SWARM)
    console.print(swarm_table(s))
    console.print()
    v = verdict(s)
    lines = v.lines()
    console.print(_para(lines[0], width))
    for line in lines[1:]:
        console.print(_para(line, width, "  - ", "    "))
    for n in s.notes:
        console.print(_para(n, width, "note: "))
    for line in run_lines(run or RunInfo(), width):
        console.print(line)
    return "".join(line.rstrip() + "\n" for line in buf.getvalue().splitlines())
