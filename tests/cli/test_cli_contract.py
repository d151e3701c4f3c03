"""The `droneswarm` command's contract with its users, tried as a user would.

Every error a user can type is one line on stderr starting `droneswarm: error:`, exit 2,
no traceback, and nothing is created (no run folder, no logs/latest); a closed pipe ends
quietly; SIGTERM ends a flight like SIGINT: vehicles told, log closed, plans, map and
summary written, exit 143. Each case runs the real command in a subprocess.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from droneswarm import __version__
from droneswarm.cli import main
from droneswarm.logs import FlightLog, FlightRecorder
from sitl.scenario import scenario_path

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONWARNINGS": "ignore"}


def _run(*args: str, cwd: Path, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "droneswarm.cli", *args], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=timeout_s, check=False)


def _main(capsys: pytest.CaptureFixture[str], *args: str) -> subprocess.CompletedProcess[str]:
    """The command in this process (the same main() the console script calls)."""
    try:
        rc = main(list(args))
    except SystemExit as exc:  # argparse's own --help / --version / usage errors
        rc = int(exc.code or 0)
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), rc, out, err)


def _one_line_error(p: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("droneswarm: error: "), p.stderr
    assert "Traceback" not in p.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_version_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    p = _main(capsys, "--version")
    assert p.returncode == 0 and p.stdout.strip() == f"droneswarm {__version__}"
    for cmd in (["fly"], ["replay"], ["logs", "info"], ["logs", "import"], ["logs", "export"],
                ["logs", "recover"]):
        h = _main(capsys, *cmd, "--help")
        assert h.returncode == 0, h.stderr
        block = h.stdout.partition("positional arguments:\n")[2].partition("\n\n")[0]
        for line in block.splitlines():  # every positional is described
            assert len(line.split()) >= 3, (cmd, line)
    fly = _main(capsys, "fly", "--help").stdout
    assert "(default: logs)" in fly and "--base-port" in fly and "--on-exit" in fly


@pytest.mark.parametrize(("args", "needles"), [
    (["fly", "--scenario", "missing.json"], ["missing.json", "does not exist"]),
    (["fly", "--scenario", "bad.json"], ["bad.json", "not valid JSON"]),
    (["fly", "--scenario", "wrong.json"], ["vehicles[0].sysid"]),
    (["fly", "--set", "fusion.gate_confidense=0.9"], ["gate_confidense", "gate_confidence"]),
    (["fly", "--set", "sim.speedup=fast"], ["sim.speedup"]),
    (["fly", "--config", "missing.json"], ["missing.json"]),
    (["fly", "--drones", "9"], ["9 drones", "4 vehicles"]),
    (["fly", "--connect", "udp://:14540"], ["udpin://0.0.0.0:14540"]),
    (["fly", "--connect", "udpin:0.0.0.0:14550"], ["udpin://0.0.0.0:14550"]),
    (["fly", "--push-to", "nowhere"], ["HOST:PORT"]),
    (["replay", "missing.mcap"], ["missing.mcap"]),
    (["replay", "bad.json"], ["bad.json"]),
    (["logs", "info", "bad.json"], ["not an MCAP"]),
    (["logs", "import", "missing.tlog"], ["missing.tlog"]),
])
def test_user_errors_are_one_line_and_leave_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        args: list[str], needles: list[str]) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.json").write_text("{not json")
    wrong = json.loads(scenario_path("tiny").read_text())
    wrong["vehicles"][0]["sysid"] = "one"
    (tmp_path / "wrong.json").write_text(json.dumps(wrong))
    p = _main(capsys, *args, *(["--quiet"] if args[0] == "fly" else []))
    _one_line_error(p, *needles)
    assert not (tmp_path / "logs").exists()  # no run folder, no latest link


def test_ports_in_use_name_the_ports_and_the_fix(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        base = s.getsockname()[1] - 1  # vehicle 1 would listen exactly there
        p = _main(capsys, "fly", "--drones", "2", "--scenario", str(scenario_path("tiny")),
                  "--base-port", str(base), "--quiet")
    _one_line_error(p, "in use", str(base + 1), "--base-port 0")
    assert not (tmp_path / "logs").exists()


def test_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    log = tmp_path / "x.mcap"
    with FlightRecorder(log, config={}, name="t") as rec:
        for i in range(200):
            rec.write_log(1_765_000_000_000_000 + i, "info", f"source{i}", "hello")
    r, w = os.pipe()
    os.close(r)  # the reader is gone before the first line is written
    try:
        p = subprocess.run([sys.executable, "-m", "droneswarm.cli", "logs", "info", str(log)],
                           cwd=tmp_path, env=ENV, stdout=w, stderr=subprocess.PIPE, text=True,
                           timeout=60, check=False)
    finally:
        os.close(w)
    assert "Traceback" not in p.stderr and p.stderr == "", p.stderr
    assert p.returncode == 141


@pytest.mark.timeout(120)
def test_sigterm_ends_a_flight_cleanly(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "droneswarm.cli", "fly", "--drones", "2", "--scenario",
           str(scenario_path("tiny")), "--speedup", "4", "--on-exit", "land", "--name", "cut"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    deadline = time.monotonic() + 90
    seen = []
    for line in proc.stdout:  # progress lines: stdout is a pipe here
        seen.append(line)
        if "survey: uploading" in line:
            break
        assert time.monotonic() < deadline, "".join(seen)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 143, (proc.returncode, err, out[-2000:])
    assert "INTERRUPTED" in out and "run folder:" in out
    runs = [p for p in (tmp_path / "logs").iterdir() if p.name != "latest"]
    assert len(runs) == 1 and (tmp_path / "logs" / "latest").resolve() == runs[0].resolve()
    run = runs[0]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["interrupted"] is True
    assert (run / "map.png").stat().st_size > 10_000
    assert sorted((run / "missions" / "survey").glob("drone_*.plan"))
    with FlightLog(run / "flight.mcap") as log:
        assert log.complete, log.problems  # closed with its summary, not left torn
