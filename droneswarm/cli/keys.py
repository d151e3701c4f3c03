"""`droneswarm keys new FILE`: make a MAVLink 2 signing key file (droneswarm.mavlink.keys)."""

from __future__ import annotations

import argparse
from pathlib import Path

from droneswarm.cli.common import HelpFormatter

DESCRIPTION = """\
Make a signing key file: 32 random bytes, readable by you only (mode 0600). Prints the
key for `droneswarm-sitl --signing-key-hex` and the MAVProxy command that sets the same
key on an ArduPilot vehicle. Fly with it: `droneswarm fly --signing-key FILE`.

  droneswarm keys new ~/.config/droneswarm/fleet.key
"""


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    keys = sub.add_parser("keys", help="MAVLink 2 signing keys: new",
                          description=DESCRIPTION, formatter_class=HelpFormatter)
    ksub = keys.add_subparsers(dest="keys_command", required=True, metavar="TOOL")
    new = ksub.add_parser("new", help="make a new key file (refuses to replace one)",
                          description=DESCRIPTION, formatter_class=HelpFormatter)
    new.add_argument("file", type=Path, help="where to write the key (must not exist)")
    new.add_argument("--force", action="store_true", help="replace an existing key file")
    keys.set_defaults(handler=main)


def main(args: argparse.Namespace) -> int:
    from droneswarm.mavlink.keys import new_key_file

    kf = new_key_file(args.file, overwrite=args.force)
    print(f"key file:        {kf.path} (mode 0600; keep it secret)")
    print(f"key (hex):       {kf.key_hex}")
    print(f"  droneswarm-sitl --signing-key-hex {kf.key_hex}")
    print(f"MAVProxy:        {kf.mavproxy_setup}")
    print(f"fly with it:     droneswarm fly --signing-key {kf.path}")
    return 0
