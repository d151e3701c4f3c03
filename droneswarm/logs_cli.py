"""`droneswarm logs import|recover|info|export`: wiring over droneswarm.logs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from droneswarm.logs import FlightLog, export_landmarks_csv, export_tum, import_tlog, recover


def run_logs_command(args: Any) -> int:
    cmd = args.logs_command
    if cmd == "import":
        out = args.out or Path(args.tlog).with_suffix(".mcap")
        print(import_tlog(args.tlog, out))
        return 0
    if cmd == "recover":
        print(recover(args.file, args.out))
        return 0
    if cmd == "info":
        with FlightLog(args.file) as log:
            print(f"{args.file}: {'complete' if log.complete else 'INCOMPLETE (see problems)'}")
            for ch in log.channels():
                print(f"  {ch.topic:48s} {ch.schema_name:28s} {ch.message_count}")
            for p in log.problems:
                print(f"  problem: {p}")
        return 0
    if cmd == "export":
        out_dir = args.out or Path(args.file).parent / "export"
        with FlightLog(args.file) as log:
            print(export_tum(log, out_dir))
            print(export_landmarks_csv(log, out_dir / "landmarks.csv"))
        return 0
    raise AssertionError(cmd)
