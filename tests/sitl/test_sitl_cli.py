"""`droneswarm-sitl` as its own process: prints the port layout, stops cleanly on Ctrl-C;
a port that is taken gives a clear error."""

from __future__ import annotations

import asyncio
import signal
import socket
import sys

import pytest

from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path


async def test_cli_prints_ports_and_exits_cleanly_on_sigint(make_gcs: object) -> None:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "sitl",
        "--scenario",
        str(scenario_path("tiny")),
        "--base-port",
        "0",
        "--speedup",
        "5",
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None
        lines = []
        while not lines or not lines[-1].startswith("Ctrl-C"):
            raw = await asyncio.wait_for(proc.stdout.readline(), 20.0)
            assert raw, "droneswarm-sitl ended early"
            lines.append(raw.decode().strip())
        urls = [ln.split("connect: ")[1] for ln in lines if "connect: udpout://" in ln]
        assert len(urls) == 2
        port = int(urls[0].rsplit(":", 1)[1])
        g = await make_gcs(port)  # type: ignore[operator]
        hb = await g.recv("HEARTBEAT", timeout_s=10.0)
        assert hb.get_srcSystem() == 1
        proc.send_signal(signal.SIGINT)
        rc = await asyncio.wait_for(proc.wait(), 20.0)
        out = (await proc.stdout.read()).decode()
        assert rc == 0
        assert "stopped at sim time" in out
        assert "the fleet kept speed-up 5" in out or "fell behind the wall clock" in out
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


async def test_port_in_use_is_a_clear_error() -> None:
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        fleet = SimFleet(load_scenario(scenario_path("tiny")), base_port=port - 1, speedup=0)
        with pytest.raises(OSError, match=rf"vehicle 1 to 127.0.0.1:{port}"):
            async with fleet:
                pass
    finally:
        taken.close()


@pytest.mark.parametrize(
    ("flags", "message"),
    [(["--signing-key-hex", "zz"], "not hex digits"),
     (["--signing-key-hex", "ab" * 16], "expected 32 bytes"),
     (["--signing-key", "/nonexistent/fleet.key"], "no such key file")],
)  # fmt: skip
def test_bad_signing_keys_are_one_line_errors(flags: list[str], message: str, capsys) -> None:  # type: ignore[no-untyped-def]
    from sitl.cli import main

    assert main(["--scenario", str(scenario_path("tiny")), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("droneswarm-sitl: ") and message in err


def test_signing_key_file_gives_the_fleet_its_key(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import argparse

    from droneswarm.mavlink.keys import new_key_file
    from sitl.cli import _signing_key

    kf = new_key_file(tmp_path / "fleet.key")
    from_file = argparse.Namespace(signing_key=str(kf.path), signing_key_hex=None)
    assert _signing_key(from_file) == kf.key
    hexed = argparse.Namespace(signing_key=None, signing_key_hex=kf.key_hex)
    assert _signing_key(hexed) == kf.key  # the hex `droneswarm keys new` prints: the same key


def test_the_pacing_line_says_whether_the_fleet_kept_real_time() -> None:
    """A fleet that fell behind says so at the end (a latency measured against it is
    late by that much), one that kept its pace says how close it stayed."""
    fleet = SimFleet(load_scenario(scenario_path("tiny")), speedup=1.0)
    fleet.max_lag_s = 0.04
    assert fleet.pacing() == "kept speed-up 1 (at most 40 ms behind the wall clock)"
    fleet.max_lag_s, fleet.resyncs = 2.6, 3
    assert fleet.pacing().startswith("fell behind the wall clock by up to 2.6 s and gave up "
                                     "catching up 3 time(s)")
    assert "stepped" in SimFleet(load_scenario(scenario_path("tiny")), speedup=0).pacing()
    assert "as fast as" in SimFleet(load_scenario(scenario_path("tiny")),
                                    speedup=float("inf")).pacing()
