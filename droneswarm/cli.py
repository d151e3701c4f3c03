"""The `droneswarm` command: argument wiring only; the work is in the library.

    droneswarm fly --sim 4                      # bundled sitl fleet, default scenario
    droneswarm fly --connect udpout://127.0.0.1:14541 --connect ...
    droneswarm replay logs/latest/flight.mcap [--fast | --rate R] [--set key=value ...]
    droneswarm logs import FLIGHT.tlog | logs recover FILE | logs info FILE | logs export FILE

Library errors (droneswarm.errors.DroneswarmError) become a one-line message and exit
code 2; Ctrl-C exits 130 after the flight has been cleaned up.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

from droneswarm.errors import DroneswarmError


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="JSON configuration file (unknown keys rejected)")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override one setting, e.g. fusion.gate_confidence=0.99 (repeatable)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="droneswarm", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    fly = sub.add_parser("fly", help="fly a survey with the swarm, fuse, merge, re-plan, log")
    src = fly.add_mutually_exclusive_group()
    src.add_argument("--sim", type=int, metavar="N", help="start the bundled sitl fleet (N drones)")
    src.add_argument("--connect", action="append", metavar="URL", default=[],
                     help="MAVLink endpoint URL (udpin, udpout, tcpout, serial); repeatable")
    fly.add_argument("--scenario", type=Path, help="sitl scenario JSON (default: the bundled one)")
    fly.add_argument("--speedup", type=float, help="sitl time speed-up (default from config)")
    fly.add_argument("--seed", type=int, help="sitl seed")
    fly.add_argument("--logs", type=Path, default=Path("logs"), help="folder for run folders")
    fly.add_argument("--name", default="fly", help="run name (folder suffix)")
    fly.add_argument("--no-revisit", action="store_true", help="stop after the survey")
    fly.add_argument("--quiet", action="store_true", help="no live table")
    _add_config_args(fly)

    rep = sub.add_parser("replay", help="re-run the supervisor on a recorded flight (MCAP, .tlog)")
    rep.add_argument("log", type=Path)
    speed = rep.add_mutually_exclusive_group()
    speed.add_argument("--fast", action="store_true", help="as fast as possible (default)")
    speed.add_argument("--rate", type=float, help="replay at R times recorded speed")
    rep.add_argument("--start", type=float, help="start at S seconds into the log")
    rep.add_argument("--end", type=float, help="stop at E seconds into the log")
    rep.add_argument("--out", type=Path, help="where to write the new log (default: beside)")
    _add_config_args(rep)

    logs = sub.add_parser("logs", help="flight log tools")
    lsub = logs.add_subparsers(dest="logs_command", required=True)
    imp = lsub.add_parser("import", help="convert a MAVLink .tlog into droneswarm's MCAP layout")
    imp.add_argument("tlog", type=Path)
    imp.add_argument("--out", type=Path)
    rec = lsub.add_parser("recover", help="read back what a killed run left, report what was lost")
    rec.add_argument("file", type=Path)
    rec.add_argument("--out", type=Path)
    info = lsub.add_parser("info", help="channels, counts, duration and metadata of a log")
    info.add_argument("file", type=Path)
    exp = lsub.add_parser("export", help="trajectories (TUM) and landmarks (CSV) from a log")
    exp.add_argument("file", type=Path)
    exp.add_argument("--out", type=Path, help="output folder (default: beside the log)")
    return parser


def _run(args: argparse.Namespace) -> int:
    if args.command == "fly":
        from droneswarm.flight import run_fly_command

        return asyncio.run(run_fly_command(args))
    if args.command == "replay":
        from droneswarm.replay_job import run_replay_command

        return asyncio.run(run_replay_command(args))
    if args.command == "logs":
        from droneswarm.logs_cli import run_logs_command

        return run_logs_command(args)
    raise AssertionError(args.command)  # argparse guarantees one of the above


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except DroneswarmError as exc:
        print(f"droneswarm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("droneswarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
