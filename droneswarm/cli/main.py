"""The `droneswarm` command's entry point and its error contract.

    droneswarm fly [--drones N | --connect URL ...]     fly, fuse, merge, revisit, log
    droneswarm replay LOG.mcap|FLIGHT.tlog              re-run a recorded flight
    droneswarm logs import|recover|info|export FILE     flight log tools
    droneswarm keys new FILE                            a MAVLink 2 signing key file

Every error a user can cause is one line on stderr and exit code 2 (`droneswarm: error:
...`, naming what was wrong and the fix when there is one); SIGINT / SIGTERM exit 130 /
143 after cleaning up; a closed pipe (`... | head`) ends quietly.
"""

from __future__ import annotations

import argparse
import os
import sys

from droneswarm import __version__
from droneswarm.cli import fly, keys, logs, replay
from droneswarm.cli.common import HelpFormatter, Interrupted
from droneswarm.errors import DroneswarmError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="droneswarm", formatter_class=HelpFormatter,
        description="droneswarm: fly a drone swarm over MAVLink, fuse what it sees into one "
                    "world model, and replay its flight logs.")
    parser.add_argument("--version", action="version", version=f"droneswarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    fly.add_parser(sub)
    replay.add_parser(sub)
    logs.add_parser(sub)
    keys.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return int(args.handler(args))
    except DroneswarmError as exc:
        return _fail(str(exc))
    except (FileNotFoundError, IsADirectoryError, PermissionError, NotADirectoryError) as exc:
        return _fail(f"{exc.filename}: {exc.strerror}" if exc.filename else str(exc))
    except Interrupted as exc:
        print(f"droneswarm: interrupted ({exc})", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("droneswarm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader went away (`droneswarm logs info F | head`): no traceback, no noise
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


def _fail(message: str) -> int:
    print(f"droneswarm: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
