"""What `droneswarm fly` shows while it flies, and the summary it prints at the end.

`LiveDisplay` draws with rich (the fleet table plus a progress bar) when stdout is a
terminal; `LineDisplay` prints a progress line every few seconds and each status line
when it is not (make, CI, nohup, a pipe); `--quiet` gets droneswarm.jobs.progress's
NullProgress. All three satisfy droneswarm.jobs.progress.Progress, so the job never
branches on which it has.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import TextIO

from rich.console import Console, Group
from rich.live import Live
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn
from rich.progress import Progress as Bar
from rich.table import Table

from droneswarm.jobs.fly import FlightResult
from droneswarm.jobs.progress import NullProgress, Progress
from droneswarm.report.summary import summary_text
from droneswarm.world import WorldModel

QuietDisplay = NullProgress  # the name the tests and older scripts use


def fleet_table(world: WorldModel, detections: dict[int, int] | None = None) -> Table:
    """One row per drone; positions in the world frame (NED m) when the frame is known."""
    table = Table(title=f"droneswarm: world v{world.version}", expand=False)
    for col in ("drone", "mode", "armed", "N m", "E m", "alt m", "frame", "battery", "link", "obs",
                "refused"):
        table.add_column(col, justify="right" if col not in ("mode", "frame", "link") else "left")
    for sysid, d in sorted(world.drones.items()):
        n, e, down = (float(v) for v in d.position_m)
        link = "[green]ok" if d.link_ok else "[red]LOST"
        frame = "known" if d.frame_known else "[yellow]unaligned"
        mode = f"[red]{d.mode} (faulty)" if d.faulty else d.mode
        obs = (detections or {}).get(sysid, 0)
        refused = d.security_refused  # frames refused by signing or pinning (security.py)
        table.add_row(
            str(sysid), mode, "yes" if d.armed else "no", f"{n:7.1f}", f"{e:7.1f}",
            f"{-down:5.1f}", frame, f"{d.battery_pct:5.1f}%", link, str(obs),
            f"[red]{refused}" if refused else "0",
        )
    table.caption = (
        f"{len(world.landmarks)} landmarks, {len(world.targets)} targets, "
        f"{world.rejected_observations} observations rejected or quarantined"
    )
    return table


class LiveDisplay:
    """A rich Live view, refreshed by update(); safe to call from the event loop."""

    def __init__(self, console: Console | None = None) -> None:
        self._console = console or Console()
        self._progress = Bar(
            TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
            TimeElapsedColumn(), console=self._console,
        )
        self._task = self._progress.add_task("starting", total=1.0)
        self._live = Live(console=self._console, refresh_per_second=4, transient=False)
        self.detections: dict[int, int] = {}

    def __enter__(self) -> LiveDisplay:
        self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._live.__exit__(None, None, None)

    def update(self, world: WorldModel, progress: float, phase: str,
               detections: dict[int, int] | None = None) -> None:
        if detections is not None:
            self.detections = dict(detections)
        self._progress.update(self._task, completed=max(0.0, min(1.0, progress)), description=phase)
        self._live.update(Group(fleet_table(world, self.detections), self._progress))

    def status(self, message: str) -> None:
        self._console.print(message, markup=False, highlight=False)


class LineDisplay:
    """Plain progress lines for logs and pipes: every status line, and one line per drone
    state summary at most every `every_s` wall seconds (and at each phase change)."""

    def __init__(self, out: TextIO | None = None, every_s: float = 5.0) -> None:
        self._out = out or sys.stdout
        self._every_s = every_s
        self._last = -float("inf")
        self._phase = ""
        self._t0 = time.monotonic()

    def __enter__(self) -> LineDisplay:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def _say(self, text: str) -> None:
        print(f"[{time.monotonic() - self._t0:6.1f} s] {text}", file=self._out, flush=True)

    def status(self, message: str) -> None:
        self._say(message)

    def update(self, world: WorldModel, progress: float, phase: str,
               detections: dict[int, int] | None = None) -> None:
        now = time.monotonic()
        if phase == self._phase and now - self._last < self._every_s:
            return
        self._phase, self._last = phase, now
        drones = " ".join(
            f"{s}:{d.mode}{'!' if d.faulty else ''}{'' if d.link_ok else '(lost)'}"
            for s, d in sorted(world.drones.items()))
        self._say(f"{phase} {progress * 100:3.0f}% | world v{world.version}: "
                  f"{len(world.landmarks)} landmarks, {world.rejected_observations} rejected | "
                  f"{drones}")


def make_display(quiet: bool = False) -> Progress:
    """LiveDisplay on a terminal, LineDisplay on a pipe, NullProgress with quiet."""
    if quiet:
        return NullProgress()
    if not sys.stdout.isatty():
        return LineDisplay()
    return LiveDisplay()


def print_result(result: FlightResult, wall_s: float, out: TextIO | None = None) -> None:
    """The end of `droneswarm fly`: summary tables, phases, warnings, where things are."""
    out = out or sys.stdout
    print(summary_text(result.summary, result.has_truth), file=out, end="")
    for ph in result.phases:
        print(f"{ph.name}: drones {list(ph.drones)} in {ph.wall_s:.1f} s", file=out)
    for w in result.warnings:
        print(f"warning: {w}", file=out)
    if result.interrupted:
        told = ", ".join(f"drone {s}: {w}" for s, w in sorted(result.on_exit.items()))
        print(f"INTERRUPTED: {told or 'vehicles not told anything (on_exit none)'}", file=out)
    print(f"run folder: {result.run_dir}", file=out)
    print(f"flight log: {result.log_path}", file=out)
    for f in result.files:
        print(f"  {_rel(f, result.run_dir)}", file=out)
    faulty = result.build.world.faulty_drones
    print(f"faulty drones: {faulty if faulty else 'none'}; "
          f"{len(result.build.world.landmarks)} landmarks; wall time {wall_s:.1f} s", file=out)


def _rel(f: Path, root: Path) -> str:
    try:
        return str(f.relative_to(root))
    except ValueError:
        return str(f)
