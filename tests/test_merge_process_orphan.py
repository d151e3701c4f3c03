"""The merge process does not outlive a supervisor killed outright.

A process that is SIGKILLed runs no cleanup, so WorldStream.close() never stops its merge
process: the process must notice on its own (droneswarm.world.stream.exit_with_parent).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from droneswarm.errors import ConfigError
from droneswarm.geo import GeoOrigin
from droneswarm.settings import SwarmSettings
from droneswarm.world.build import BuildSettings
from droneswarm.world.stream import WorldStream

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import os, signal, sys
from droneswarm.geo import GeoOrigin
from droneswarm.world.build import BuildSettings
from droneswarm.world.stream import WorldStream

stream = WorldStream(GeoOrigin(47.0, 8.0, 400.0), BuildSettings(), merge_process=True)
print(stream._in_process(os.getpid), flush=True)  # the merge process's pid
os.kill(os.getpid(), signal.SIGKILL)  # no close(), no atexit, no finally
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


def test_a_killed_supervisor_leaves_no_merge_process() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # Popen and one line: an orphan would hold the stdout pipe open (run() would wait)
    with subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE,
                          stderr=subprocess.DEVNULL, text=True, env=env, cwd=ROOT) as proc:
        assert proc.stdout is not None
        merge_pid = int(proc.stdout.readline())
        assert proc.wait(timeout=30) == -9
    deadline = time.monotonic() + 10.0  # the watch polls every 0.5 s
    while _alive(merge_pid) and time.monotonic() < deadline:
        time.sleep(0.05)  # polling the event (the process's exit), bounded by the deadline
    assert not _alive(merge_pid), f"merge process {merge_pid} outlived its killed parent"


def test_the_merge_process_runs_below_the_supervisors_priority() -> None:
    ours = os.nice(0)
    with WorldStream(GeoOrigin(47.0, 8.0, 400.0), BuildSettings(), merge_process=True,
                     merge_nice=7) as stream:
        child = stream._in_process(os.nice, 0)  # the merge process's own niceness
    assert child == min(19, ours + 7)


def test_a_merge_niceness_out_of_range_is_refused_by_name() -> None:
    for bad in ("-1", "20"):
        with pytest.raises(ConfigError, match="merge_nice"):
            SwarmSettings().override([f"supervisor.merge_nice={bad}"])


def test_the_merge_timeout_settings_are_checked_and_reach_the_stream() -> None:
    for bad, name in (("supervisor.merge_timeout_s=-1", "merge_timeout_s"),
                      ("supervisor.merge_timeout_s=nan", "merge_timeout_s"),
                      ("supervisor.merge_timeout_factor=0.5", "merge_timeout_factor")):
        with pytest.raises(ConfigError, match=name):
            SwarmSettings().override([bad])
    from droneswarm.swarm.supervisor import SwarmSupervisor

    for given, want in (("60", 60.0), ("0", None)):
        settings = SwarmSettings().override([f"supervisor.merge_timeout_s={given}"])
        sup = SwarmSupervisor(["udpin:127.0.0.1:14551"], config=settings.supervisor)
        assert sup._stream is not None and sup._stream.merge_timeout == want
