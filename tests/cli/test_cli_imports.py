"""`droneswarm --help` and a usage error do not load the stack.

Building the parser imports only the CLI modules; GTSAM, scipy, matplotlib, numba, the
supervisor and the jobs are imported by the command that needs them. Before, every
`droneswarm ...` paid about 4 s of CPU in imports before it could print its help or a
usage error. Checked in a fresh interpreter, by what it imported (not by time).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("gtsam", "scipy", "matplotlib", "numba", "pymavlink", "mcap", "pydantic",
         "droneswarm.settings", "droneswarm.jobs", "droneswarm.swarm.supervisor",
         "droneswarm.mapping", "droneswarm.fusion", "droneswarm.world", "droneswarm.logs")

PROBE = """
import contextlib, io, json, sys
from droneswarm.cli.main import build_parser, main
argv = json.loads(sys.argv[1])
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    try:
        main(argv)
    except SystemExit:
        pass
print(json.dumps(sorted(sys.modules)))
"""


def _imported(argv: list[str]) -> list[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", PROBE, json.dumps(argv)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=60, check=True)
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


def _heavy(mods: list[str]) -> list[str]:
    return [m for m in mods if any(m == h or m.startswith(h + ".") for h in HEAVY)]


@pytest.mark.parametrize("argv", [
    ["--help"], ["fly", "--help"], ["replay", "--help"], ["logs", "--help"],
    ["logs", "info", "--help"], ["keys", "new", "--help"],
    ["fly", "--on-exit", "bogus"],  # a usage error argparse catches
    ["nonsense"],
])
def test_help_and_usage_errors_load_no_stack(argv: list[str]) -> None:
    assert _heavy(_imported(argv)) == []


def test_the_probe_sees_a_command_that_does_load_the_stack(tmp_path: Path) -> None:
    """The check can fail: `logs info` on a missing file runs its handler, which imports
    droneswarm.logs (and fails with exit 2 naming the file)."""
    mods = _imported(["logs", "info", str(tmp_path / "missing.mcap")])
    assert "droneswarm.logs" in mods
