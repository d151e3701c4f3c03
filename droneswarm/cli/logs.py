"""`droneswarm logs import|recover|info|export`: wiring over droneswarm.logs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from droneswarm.cli.common import HelpFormatter


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    logs = sub.add_parser("logs", help="flight log tools: import, recover, info, export",
                          formatter_class=HelpFormatter)
    lsub = logs.add_subparsers(dest="logs_command", required=True, metavar="TOOL")
    imp = lsub.add_parser("import", help="convert a MAVLink .tlog into droneswarm's MCAP layout",
                          formatter_class=HelpFormatter)
    imp.add_argument("tlog", type=Path, help="the MAVLink telemetry log (.tlog) to convert")
    imp.add_argument("--out", type=Path, metavar="FILE",
                     help="the MCAP file to write (default: beside the tlog, .mcap)")
    rec = lsub.add_parser("recover", help="read back what a killed run left, report what was "
                          "lost", formatter_class=HelpFormatter)
    rec.add_argument("file", type=Path, help="the damaged or unfinished MCAP log")
    rec.add_argument("--out", type=Path, metavar="FILE",
                     help="the repaired log (default: beside it, .recovered.mcap)")
    info = lsub.add_parser("info", help="duration, start/end, metadata, channels with counts "
                           "and damage of a log (every chunk is checked)",
                           formatter_class=HelpFormatter)
    info.add_argument("file", type=Path, help="the MCAP log to describe")
    exp = lsub.add_parser("export", help="trajectories (TUM, for evo) and landmarks (CSV)",
                          formatter_class=HelpFormatter)
    exp.add_argument("file", type=Path, help="the MCAP log to export from")
    exp.add_argument("--out", type=Path, metavar="DIR",
                     help="output folder (default: beside the log, export/)")
    logs.set_defaults(handler=run_logs_command)


def run_logs_command(args: Any) -> int:
    from droneswarm.logs import FlightLog, export_landmarks_csv, export_tum, import_tlog, recover
    from droneswarm.logs.info import log_info

    cmd = args.logs_command
    if cmd == "import":
        out = args.out or Path(args.tlog).with_suffix(".mcap")
        print(import_tlog(args.tlog, out))
        return 0
    if cmd == "recover":
        print(recover(args.file, args.out))
        return 0
    if cmd == "info":
        print(log_info(args.file))
        return 0
    if cmd == "export":
        out_dir = args.out or Path(args.file).parent / "export"
        with FlightLog(args.file) as log:
            rep = export_tum(log, out_dir)
            for w in rep.warnings:
                print(f"droneswarm: warning: {w}", file=sys.stderr)
            rep.warnings = []
            print(rep)
            if log.world_at_us(2**63 - 1) is not None:
                print(export_landmarks_csv(log, out_dir / "landmarks.csv"))
            else:
                print("landmarks: none (the log has no world model)")
        return 0
    raise AssertionError(cmd)
