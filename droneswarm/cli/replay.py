"""`droneswarm replay`: arguments -> ReplayRequest -> droneswarm.jobs.replay -> report."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from droneswarm.cli.common import HelpFormatter, add_config_args, run

DESCRIPTION = """\
Re-run the supervisor on a recorded flight (a droneswarm MCAP log, or a MAVLink .tlog):
the recorded MAVLink bytes go through the same links, adapters and world builds. With
the recorded settings it checks that the final world model is bit-identical to the
recorded one (exit 1 if not); with --set or --config it is a what-if. It always writes
a new log, under --logs. --fast trusts the log for the two costly stages and rebuilds
and compares every world version from them: the recorded merges, and each drone's
recorded events (/swarm/inputs) instead of the frames (--frames: parse the frames again).

  droneswarm replay logs/latest/flight.mcap
  droneswarm replay logs/latest/flight.mcap --fast
  droneswarm replay logs/latest/flight.mcap --set fusion.gate_confidence=0.99
"""


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("replay", help="re-run the supervisor on a recorded flight",
                       description=DESCRIPTION, formatter_class=HelpFormatter)
    p.add_argument("log", type=Path, help="the flight to replay: FILE.mcap or FILE.tlog")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--fast", action="store_true",
                       help="as fast as possible, and take each pose-graph merge the log "
                            "recorded (/swarm/merge) instead of solving it again when its "
                            "inputs match bit for bit, and each drone's recorded events "
                            "(/swarm/inputs) instead of parsing the frames again; every "
                            "version is rebuilt and compared as always (without --fast and "
                            "--rate: as fast as possible, frames parsed and every merge "
                            "solved again)")
    speed.add_argument("--rate", type=float, metavar="R",
                       help="replay at R times the recorded speed")
    p.add_argument("--frames", action="store_true",
                   help="with --fast: parse the recorded frames again (transport, "
                        "signatures, adapters) instead of taking the recorded events")
    p.add_argument("--start", type=float, metavar="S", help="start S seconds into the log")
    p.add_argument("--end", type=float, metavar="E", help="stop E seconds into the log")
    p.add_argument("--out", type=Path, metavar="FILE",
                   help="the new log (default: --logs/replay-<UTC time>.mcap)")
    p.add_argument("--logs", type=Path, default=Path("logs"), metavar="DIR",
                   help="folder for the new log")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="verify the recorded frames' signatures with this key file, as live "
                        "(default: the recorded signing.key_file, while it exists)")
    add_config_args(p)
    p.set_defaults(handler=main)


@contextlib.contextmanager
def _progress_bar() -> Iterator[Callable[[float, str], None] | None]:
    """A transient bar on stderr while a replay runs, when stderr is a terminal (else
    nothing: the result is what a pipe or a log file wants)."""
    if not sys.stderr.isatty():
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("replay"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task("reading the log", total=1.0)

        def update(done: float, what: str) -> None:
            bar.update(task, completed=done, description=what)

        yield update


def main(args: argparse.Namespace) -> int:
    from droneswarm.errors import ConfigError
    from droneswarm.jobs.replay import ReplayRequest, replay

    if args.frames and not args.fast:
        raise ConfigError("--frames goes with --fast (without --fast the frames are always "
                          "parsed again)")
    req = ReplayRequest(log=args.log, overrides=tuple(args.overrides), config_file=args.config,
                        rate=args.rate, start_s=args.start, end_s=args.end, out=args.out,
                        logs_root=args.logs, signing_key=args.signing_key,
                        reuse_merges=args.fast, from_frames=args.frames)

    async def go(_register: Callable[[Callable[[], None]], None]) -> int:
        with _progress_bar() as progress:
            result = await replay(req, progress)
        print(result)
        return 1 if result.reproduced is False else 0

    return run(go, graceful=False)
