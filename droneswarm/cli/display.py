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
from droneswarm.report.summary import RunInfo
from droneswarm.report.tables import WIDTH, summary_text
from droneswarm.world import WorldModel
from droneswarm.world.model import DroneEstimate

QuietDisplay = NullProgress  # the name the tests and older scripts use


_REFUSED = " frames REFUSED"  # the security word's suffix (the live table has a column)


def drone_issues(d: DroneEstimate) -> list[str]:
    """Short words for what is wrong with one drone, for the live table's "issues" column
    and the progress lines. The hook for link and security findings: when the world model
    reports more per drone (equivocation, packet loss, ...), add one short word per
    finding here and both displays show it. Frames refused by link security (signing,
    pinning) are here already."""
    out = []
    if d.faulty:
        out.append("QUARANTINED")
    if not d.link_ok:
        out.append("LINK LOST")
    if d.security_refused:
        out.append(f"{d.security_refused}{_REFUSED}")
    return out


def fleet_table(world: WorldModel, detections: dict[int, int] | None = None) -> Table:
    """One row per drone; positions in the world frame (NED m) when the frame is known.
    Fits 100 columns: link loss and quarantine are words in "issues", the one column that
    may wrap, so a narrower terminal does not cut a number short first; "refused" counts
    the frames claiming the drone that link security refused (signing, pinning;
    droneswarm.mavlink.security)."""
    table = Table(title=f"droneswarm: world v{world.version}", expand=False)
    left = ("mode", "frame", "issues")
    for col in ("id", "mode", "arm", "N m", "E m", "alt m", "frame", "bat%", "obs",
                "issues", "refused"):
        table.add_column(col, justify="left" if col in left else "right",
                         no_wrap=col != "issues")
    for sysid, d in sorted(world.drones.items()):
        n, e, down = (float(v) for v in d.position_m)
        frame = "known" if d.frame_known else "[yellow]unaligned"
        obs = (detections or {}).get(sysid, 0)
        issues = [w for w in drone_issues(d) if not w.endswith(_REFUSED)]  # own column
        refused = d.security_refused
        table.add_row(
            str(sysid), d.mode, "yes" if d.armed else "no", f"{n:.1f}", f"{e:.1f}",
            f"{-down:.1f}", frame, f"{d.battery_pct:.0f}", str(obs),
            f"[red]{' '.join(issues)}" if issues else "-",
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


def _quarantine_change(world: WorldModel, sysid: int) -> str:
    """'QUARANTINED (why)' or 'quarantine cleared (...)' for a drone whose state changed.

    A drone quarantined early because it disagreed with a liar not yet out is released
    once its tests are re-run without that liar: the line says so, so a user watching a
    flight sees a release as the rule working, not the trust flapping."""
    d = world.drones[sysid]
    if d.faulty:
        # the test's name only: the summary has its p-value (a live p at the threshold
        # prints as "log10 p=-4.0 < -4.0", which reads as a contradiction)
        why = d.fault_evidence.removeprefix("quarantined: ").split(";", 1)[0]
        why = why.split(" (log10", 1)[0].strip()
        return f"QUARANTINED ({why})" if why else "QUARANTINED"
    others = sorted(s for s, o in world.drones.items() if o.faulty and s != sysid)
    if others:
        names = ", ".join(map(str, others))
        return (f"quarantine cleared (its tests pass without drone{'s' if len(others) > 1 else ''}"
                f" {names})")
    return "quarantine cleared (its tests pass)"


class LineDisplay:
    """Plain progress lines for logs and pipes (make, CI, nohup): every status line; a
    progress line at each phase change and at most every `every_s` wall seconds; and a
    line as soon as a drone's mode, frame, link or quarantine changes. Lines look like

        [  32.5 s] revisit  78% | world v8: 12 tags, 147 obs rejected
                   | drone 1 AUTO 120 obs | drone 2 RTL 147 obs QUARANTINED | ...
        [  33.0 s] drone 3: link LOST
        [  40.1 s] drones 1, 3, 4: mode RTL -> AUTO

    (one line each; wrapped here). Times are wall seconds since the display was made.
    """

    def __init__(self, out: TextIO | None = None, every_s: float = 5.0) -> None:
        self._out = out or sys.stdout
        self._every_s = every_s
        self._last = -float("inf")
        self._phase = ""
        self._t0 = time.monotonic()
        self._states: dict[int, tuple[str, bool, bool, bool]] = {}

    def __enter__(self) -> LineDisplay:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def _say(self, text: str) -> None:
        print(f"[{time.monotonic() - self._t0:6.1f} s] {text}", file=self._out, flush=True)

    def status(self, message: str) -> None:
        self._say(message)

    def _changes(self, world: WorldModel) -> list[str]:
        """One line per kind of change since the last update, naming the drones."""
        out: dict[str, list[int]] = {}
        for s, d in sorted(world.drones.items()):
            now = (d.mode, d.frame_known, d.link_ok, d.faulty)
            was = self._states.get(s)
            self._states[s] = now
            if was is None or was == now:
                continue
            what = []
            if was[0] != now[0]:
                what.append(f"mode {was[0]} -> {now[0]}")
            if was[1] != now[1]:
                what.append("frame known" if now[1] else "frame LOST")
            if was[2] != now[2]:
                what.append("link back" if now[2] else "link LOST")
            if was[3] != now[3]:
                what.append(_quarantine_change(world, s))
            out.setdefault(", ".join(what), []).append(s)
        return [f"drone{'s' if len(ss) > 1 else ''} {', '.join(map(str, ss))}: {what}"
                for what, ss in out.items()]

    def update(self, world: WorldModel, progress: float, phase: str,
               detections: dict[int, int] | None = None) -> None:
        for line in self._changes(world):
            self._say(line)
        now = time.monotonic()
        if phase == self._phase and now - self._last < self._every_s:
            return
        self._phase, self._last = phase, now
        det = detections or {}
        drones = " | ".join(
            " ".join([f"drone {s} {d.mode}", *([f"{det[s]} obs"] if s in det else []),
                      *drone_issues(d)])
            for s, d in sorted(world.drones.items()))
        self._say(f"{phase} {progress * 100:3.0f}% | world v{world.version}: "
                  f"{len(world.landmarks)} tags, {world.rejected_observations} obs rejected"
                  + (f" | {drones}" if drones else ""))


def make_display(quiet: bool = False) -> Progress:
    """LiveDisplay on a terminal, LineDisplay on a pipe, NullProgress with quiet."""
    if quiet:
        return NullProgress()
    if not sys.stdout.isatty():
        return LineDisplay()
    return LiveDisplay()


def print_result(result: FlightResult, wall_s: float, out: TextIO | None = None) -> None:
    """The end of `droneswarm fly`: the summary (the text of summary.txt: tables, notes,
    verdict, phases, warnings, INTERRUPTED), then where everything is."""
    out = out or sys.stdout
    run = RunInfo.of(result.phases, result.warnings, result.interrupted, result.on_exit)
    print(summary_text(result.summary, run, WIDTH), file=out, end="")
    print(f"run folder: {result.run_dir}", file=out)
    print(f"flight log: {result.log_path}", file=out)
    for line in _file_lines(result.files, result.run_dir):
        print(f"  {line}", file=out)
    faulty = result.build.world.faulty_drones
    print(f"quarantined drones: {faulty if faulty else 'none'}; "
          f"{len(result.build.world.landmarks)} landmarks; wall time {wall_s:.1f} s"
          + ("; INTERRUPTED" if result.interrupted else ""), file=out)


def _file_lines(files: tuple[Path, ...], root: Path) -> list[str]:
    """The written files relative to the run folder; a folder with several files is one
    line ("missions/survey/: 9 files (.plan, .waypoints, .geojson)")."""
    groups: dict[str, list[str]] = {}
    for f in files:
        rel = _rel(f, root)
        folder, _, name = rel.rpartition("/")
        groups.setdefault(folder, []).append(name)
    out = []
    for folder, names in groups.items():
        if not folder or len(names) == 1:
            out += [f"{folder}/{n}" if folder else n for n in names]
        else:
            kinds = sorted({Path(n).suffix for n in names if Path(n).suffix})
            out.append(f"{folder}/: {len(names)} files ({', '.join(kinds)})")
    return out


def _rel(f: Path, root: Path) -> str:
    try:
        return str(f.relative_to(root))
    except ValueError:
        return str(f)
