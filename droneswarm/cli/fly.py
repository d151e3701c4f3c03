"""`droneswarm fly`: arguments -> FlyRequest -> droneswarm.jobs.fly -> printed summary."""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from droneswarm.cli.common import HelpFormatter, add_config_args, run, settings_of
from droneswarm.swarm.actions import ON_EXIT_CHOICES

if TYPE_CHECKING:
    from droneswarm.jobs.fly import FlyRequest

DESCRIPTION = """\
Fly a survey with the whole swarm, fuse what it sees, merge the drones' maps, re-plan a
revisit of the weakest landmarks and fly it; write the log, plans, map and summary to a
new run folder (logs/<UTC time>-<name>/, and logs/latest).

  droneswarm fly                                   # the bundled 4-drone sitl fleet
  droneswarm fly --drones 2 --scenario sitl/scenarios/tiny.json
  droneswarm fly --connect tcpout://127.0.0.1:5760 --connect tcpout://127.0.0.1:5770 \
                 --field field.geojson             # ArduPilot / PX4 vehicles, a drawn field
"""


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("fly", help="fly the swarm: survey, fuse, merge, revisit, log",
                       description=DESCRIPTION, formatter_class=HelpFormatter)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--drones", "--sim", dest="sim", type=int, metavar="N",
                     help="start the bundled sitl fleet with the scenario's first N drones "
                          "(default: all of the scenario's, when no --connect is given)")
    src.add_argument("--connect", action="append", metavar="URL", default=[],
                     help="a vehicle or router: udpin://, udpout://, tcpout://, "
                          "serial:///dev/X:BAUD (repeatable)")
    p.add_argument("--scenario", type=Path, metavar="FILE",
                   help="sitl scenario JSON (default: sitl/scenarios/default.json); with "
                        "--connect it only gives the field")
    p.add_argument("--field", type=Path, metavar="FILE",
                   help="the area to survey, in lat/lon: a GeoJSON polygon or a QGC .plan's "
                        "geofence / survey polygon (overrides the scenario's field); with "
                        "--connect the geofence is this field grown by fly.geofence_margin_m "
                        "and must contain every vehicle's home")
    p.add_argument("--speedup", type=float, help="sim seconds per wall second "
                   "(default: settings sim.speedup, 10)")
    p.add_argument("--seed", type=int, help="sitl random seed (default: sim.seed, 0)")
    p.add_argument("--base-port", type=int, metavar="P",
                   help="sitl vehicle i listens on UDP 127.0.0.1:P+i (default: sim.base_port, "
                        "0 = free ports chosen by the system)")
    p.add_argument("--push-to", action="append", default=[], metavar="HOST:PORT",
                   help="every sitl vehicle also sends to HOST:PORT, e.g. 127.0.0.1:14550 "
                        "for QGroundControl (repeatable)")
    p.add_argument("--on-exit", choices=ON_EXIT_CHOICES,
                   help="what the vehicles are told when the flight is interrupted "
                        "(default: fly.on_exit, rtl)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="sign every link with the key in FILE (`droneswarm keys new FILE`); "
                        "default: settings signing.key_file, else the bundled fleet flies "
                        "signed with a key made for the run (in the run folder's keys/)")
    p.add_argument("--no-signing", action="store_true",
                   help="fly the bundled fleet unsigned (signing.sim=false)")
    p.add_argument("--no-revisit", action="store_true", help="stop after the survey")
    p.add_argument("--quiet", action="store_true",
                   help="no live table and no progress lines; only the summary")
    p.add_argument("--logs", type=Path, default=Path("logs"), metavar="DIR",
                   help="folder for run folders")
    p.add_argument("--name", default="fly", help="run name (the run folder's suffix)")
    p.add_argument("--live", nargs="?", type=int, const=8765, default=None, metavar="PORT",
                   help="serve the log's channels live to Foxglove (WebSocket, 127.0.0.1 "
                        "only) on PORT (8765 if not given; 0 picks a free port)")
    add_config_args(p)
    p.set_defaults(handler=main)


def request_of(args: argparse.Namespace) -> FlyRequest:
    from droneswarm.jobs.fly import FlyRequest
    from droneswarm.swarm.swarm import FleetSpec

    settings = settings_of(args)
    sim: dict[str, object] = {}
    for flag, key in (("speedup", "speedup"), ("seed", "seed"), ("base_port", "base_port")):
        if getattr(args, flag) is not None:
            sim[key] = getattr(args, flag)
    if args.push_to:
        sim["push_to"] = list(args.push_to)
    overrides = [f"sim.{k}={v}" if not isinstance(v, list) else f"sim.{k}={_json(v)}"
                 for k, v in sim.items()]
    if args.on_exit is not None:
        overrides.append(f"fly.on_exit={args.on_exit}")
    if args.signing_key:
        overrides.append(f"signing.key_file={_json(str(args.signing_key))}")
    if args.no_signing:
        overrides.append("signing.sim=false")
    settings = settings.override(overrides)
    n = args.sim if args.sim is not None else (None if args.connect else 0)  # 0: all
    fleet = FleetSpec(sim=n, connect=tuple(args.connect), scenario=args.scenario,
                      field=args.field)
    return FlyRequest(fleet, settings, logs_root=args.logs, name=args.name,
                      revisit=not args.no_revisit, live_port=args.live)


def _json(v: object) -> str:
    import json

    return json.dumps(v)


def main(args: argparse.Namespace) -> int:
    from droneswarm.cli.display import make_display, print_result
    from droneswarm.jobs.fly import FlightJob

    req = request_of(args)
    t0 = time.monotonic()

    async def go(register: Callable[[Callable[[], None]], None]) -> int:
        job = FlightJob(req, make_display(args.quiet))
        register(job.stop)
        result = await job.run()
        print_result(result, time.monotonic() - t0)
        return 130 if result.interrupted else 0

    return run(go)
