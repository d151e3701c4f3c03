"""The live view: a Foxglove WebSocket protocol client (@foxglove/ws-protocol under Node)
receives LocationFix and SceneUpdate messages from a recording in progress."""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from logs_fixtures import T0_US, sample_world

from droneswarm.errors import DroneswarmError
from droneswarm.logs import FlightLog, FlightRecorder
from droneswarm.logs.errors import LiveError
from droneswarm.logs.live import LiveServer

NODE_DIR = Path(__file__).resolve().parent.parent / "node"
HOW = "run `make test` (it installs Node.js and the npm packages of tests/node)"


def _node() -> str:
    node = shutil.which("node")
    if node is None:
        pytest.fail(f"Node.js is not installed: {HOW}")
    for pkg in ("@foxglove/ws-protocol", "ws"):
        if not (NODE_DIR / "node_modules" / pkg).is_dir():
            pytest.fail(f"tests/node/node_modules/{pkg} is missing: {HOW}")
    return node


async def test_a_protocol_client_receives_fixes_and_scene_updates(tmp_path: Path) -> None:
    node = _node()
    want = {"/drone/1/fix": 3, "/swarm/landmarks": 2, "/drone/1/tf": 1}
    async with LiveServer(port=0) as live:
        assert live.host == "127.0.0.1"
        async with FlightRecorder(tmp_path / "f.mcap", config={}, mirror=live.publish,
                                  drain_interval_s=0.01) as rec:
            proc = await asyncio.create_subprocess_exec(
                node, str(NODE_DIR / "live_client.mjs"), live.url, json.dumps(want),
                cwd=NODE_DIR, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
            wait = asyncio.ensure_future(proc.communicate())
            i = 0
            try:
                while not wait.done() and i < 2000:  # a flight: fixes, transforms, worlds
                    t = T0_US + i * 100_000
                    rec.write_location_fix(1, t, 47.39 + i * 1e-6, 8.54, 500.0, np.eye(3))
                    rec.write_frame_transform(1, t, np.eye(4))
                    rec.write_world(sample_world(i + 1, 30_000_000 + i), t)
                    i += 1
                    await asyncio.wait({wait}, timeout=0.02)
                out, err = await asyncio.wait_for(wait, timeout=30)
            finally:
                if proc.returncode is None:
                    proc.kill()
                    with contextlib.suppress(Exception):
                        await wait
    assert proc.returncode == 0, (out, err)
    res = json.loads(out)
    got = res["got"]
    assert res["serverName"] == "droneswarm"
    assert got["/drone/1/fix"]["schemaName"] == "foxglove.LocationFix"
    assert got["/drone/1/fix"]["encoding"] == "json"
    assert got["/drone/1/fix"]["schemaEncoding"] == "jsonschema"
    assert got["/drone/1/fix"]["first"]["latitude"] == pytest.approx(47.39, abs=1e-3)
    assert got["/swarm/landmarks"]["schemaName"] == "foxglove.SceneUpdate"
    ents = got["/swarm/landmarks"]["first"]["entities"]
    assert [e["id"] for e in ents] == ["tag1", "tag2", "tag3"]
    assert int(got["/drone/1/fix"]["firstLogTimeNs"]) >= T0_US * 1000  # receipt time
    assert live.published >= 3 and rec.mirror_errors == 0
    with FlightLog(tmp_path / "f.mcap") as log:  # the file has what was served
        n_fix = sum(1 for _ in log.messages(["/drone/1/fix"]))
    assert n_fix == i


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.5", "example.org", "::"])
def test_only_loopback_is_served(host: str) -> None:
    with pytest.raises(LiveError, match="not a loopback") as e:
        LiveServer(host=host)
    assert isinstance(e.value, DroneswarmError)


async def test_a_port_in_use_is_a_clear_error() -> None:
    async with LiveServer(port=0) as a:
        with pytest.raises(LiveError, match="cannot serve"):
            async with LiveServer(port=a.port):
                pass
        a.publish("/events", "foxglove.Log", T0_US * 1000, b"{}")  # still serving
    a.publish("/events", "foxglove.Log", T0_US * 1000, b"{}")  # stopped: a no-op
    assert a.published == 1


def test_a_failing_mirror_does_not_stop_the_log(tmp_path: Path) -> None:
    def broken(topic: str, schema: str, t_ns: int, data: bytes) -> None:
        raise RuntimeError("viewer gone")

    with FlightRecorder(tmp_path / "f.mcap", config={}, mirror=broken) as rec:
        for k in range(5):
            rec.write_log(T0_US + k, "info", "t", "x")
    assert rec.mirror_errors == 5
    with FlightLog(tmp_path / "f.mcap") as log:
        assert sum(1 for _ in log.messages(["/events"])) == 5
