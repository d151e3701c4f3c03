"""`droneswarm-sitl`: run a scenario's simulated fleet as its own process until Ctrl-C.

    droneswarm-sitl --scenario sitl/scenarios/default.json --speedup 1 --seed 0

Prints the port layout (one `udpout://` URL per vehicle, what a ground station passes to
connect) and runs until interrupted. Exit codes: 0 after Ctrl-C / SIGTERM, 2 for a bad
scenario or argument, 1 if a port cannot be bound.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import errno
import signal
import sys

from droneswarm.mavlink.keys import load_key_file
from droneswarm.mavlink.signing import SigningKeyError
from sitl.fleet import SimFleet
from sitl.generate import grid_fleet
from sitl.scenario import ScenarioError, default_scenario_path, load_scenario


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="droneswarm-sitl", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=str(default_scenario_path()), help="scenario JSON file")
    p.add_argument(
        "--drones",
        type=int,
        default=None,
        metavar="N",
        help="N vehicles on a grid, cycling through the scenario's vehicle specs",
    )
    p.add_argument("--speedup", type=float, default=1.0, help="sim time per wall time (inf ok)")
    p.add_argument("--seed", type=int, default=0, help="seed of every noise source")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--base-port", type=int, default=14540, help="vehicle i listens on P+i")
    p.add_argument(
        "--shared-port",
        type=int,
        default=None,
        help="put every vehicle behind this one port (one link, many sysids)",
    )
    p.add_argument(
        "--push-to",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also send to this address from the start (repeatable), e.g. a "
        "ground station listening with udpin://",
    )
    key = p.add_mutually_exclusive_group()
    key.add_argument(
        "--signing-key-hex", default=None,
        help="sign with this 32-byte MAVLink 2 key (64 hex digits, as `droneswarm keys new` "
        "prints it)",
    )  # fmt: skip
    key.add_argument(
        "--signing-key", default=None, metavar="FILE",
        help="sign with the key in FILE (made by `droneswarm keys new FILE`)",
    )  # fmt: skip
    p.add_argument("--camera", choices=("geometric", "render"), default="geometric")
    return p


async def _run(fleet: SimFleet) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    async with fleet:
        print(
            f"sitl: scenario {fleet.scenario.name!r}, {len(fleet.sysids)} vehicles, "
            f"speed-up {fleet.speedup:g}, seed {fleet.seed}"
        )
        if fleet.shared_port is not None:
            print(
                f"  vehicles {fleet.sysids} share {fleet.host}:{fleet.ports[fleet.sysids[0]]}"
                f"   connect: {fleet.urls[0]}"
            )
        else:
            for (sysid, port), url in zip(fleet.ports.items(), fleet.urls, strict=True):
                print(f"  vehicle {sysid}: listens on {fleet.host}:{port}   connect: {url}")
        print("Ctrl-C to stop.", flush=True)
        await stop.wait()
    print(f"sitl: stopped at sim time {fleet.sim_time_s:.1f} s; the fleet {fleet.pacing()}")


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ScenarioError(f"--push-to: expected HOST:PORT, got {text!r}")
    return host, int(port)


def _signing_key(args: argparse.Namespace) -> bytes | None:
    if args.signing_key:
        return load_key_file(args.signing_key).key
    if args.signing_key_hex is None:
        return None
    try:
        key = bytes.fromhex(args.signing_key_hex)
    except ValueError:
        raise ScenarioError("--signing-key-hex: not hex digits") from None
    if len(key) != 32:
        raise ScenarioError("--signing-key-hex: expected 32 bytes (64 hex digits)")
    return key


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.drones is not None:
            scenario = grid_fleet(args.drones, args.scenario)
        else:
            scenario = load_scenario(args.scenario)
        key = _signing_key(args)
        if args.speedup <= 0:
            raise ScenarioError("--speedup: must be > 0")
        push_to = tuple(_host_port(a) for a in args.push_to)
        fleet = SimFleet(
            scenario,
            speedup=args.speedup,
            seed=args.seed,
            host=args.host,
            base_port=args.base_port,
            signing_key=key,
            camera_mode=args.camera,
            shared_port=args.shared_port,
            push_to=push_to,
        )
    except (ScenarioError, SigningKeyError, ValueError) as exc:
        print(f"droneswarm-sitl: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(_run(fleet))
    except OSError as exc:
        fix = (" (another fleet running?); pick other ports with --base-port P, or "
               "--base-port 0 for free ones" if exc.errno == errno.EADDRINUSE else "")
        print(f"droneswarm-sitl: error: {exc.strerror or exc}{fix}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
