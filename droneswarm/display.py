"""The live fleet table of `droneswarm fly`: drone, mode, position, battery, link, detections.

`LiveDisplay` draws with rich (a table plus a progress bar) when stdout is a terminal;
`QuietDisplay` is the do-nothing stand-in for pipes, tests and `--quiet`, so callers
never branch on whether a display exists.
"""

from __future__ import annotations

import sys
from typing import Protocol

from rich.console import Console, Group
from rich.live import Live
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from droneswarm.world import WorldModel


class Display(Protocol):
    def __enter__(self) -> Display: ...
    def __exit__(self, *exc: object) -> None: ...
    def update(self, world: WorldModel, progress: float, phase: str,
               detections: dict[int, int] | None = None) -> None: ...


class QuietDisplay:
    """Draws nothing."""

    def __enter__(self) -> QuietDisplay:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def update(self, world: WorldModel, progress: float, phase: str,
               detections: dict[int, int] | None = None) -> None:
        return None


def fleet_table(world: WorldModel, detections: dict[int, int] | None = None) -> Table:
    """One row per drone; positions in the world frame (NED m) when the frame is known."""
    table = Table(title=f"droneswarm: world v{world.version}", expand=False)
    for col in ("drone", "mode", "armed", "N m", "E m", "alt m", "frame", "battery", "link", "obs"):
        table.add_column(col, justify="right" if col not in ("mode", "frame", "link") else "left")
    for sysid, d in sorted(world.drones.items()):
        n, e, down = (float(v) for v in d.position_m)
        link = "[green]ok" if d.link_ok else "[red]LOST"
        frame = "known" if d.frame_known else "[yellow]unaligned"
        mode = f"[red]{d.mode} (faulty)" if d.faulty else d.mode
        obs = (detections or {}).get(sysid, 0)
        table.add_row(
            str(sysid), mode, "yes" if d.armed else "no", f"{n:7.1f}", f"{e:7.1f}",
            f"{-down:5.1f}", frame, f"{d.battery_pct:5.1f}%", link, str(obs),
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
        self._progress = Progress(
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


def make_display(quiet: bool = False) -> Display:
    """LiveDisplay on a terminal, QuietDisplay otherwise."""
    if quiet or not sys.stdout.isatty():
        return QuietDisplay()
    return LiveDisplay()
