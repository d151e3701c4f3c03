"""A flight's log on the one clock, its live view, and its what-if replay, end to end.

The tiny sitl scenario flies with `--live` (FlyRequest.live_port): a Foxglove WebSocket
protocol client (@foxglove/ws-protocol under Node) connects while the drones fly and
must receive LocationFix and SceneUpdate messages. The MCAP written alongside must span
only the flight (every log time is receipt time on the Unix clock), `world_at` takes
seconds from its start, `logs info` reports it complete, a what-if replay prints what
changed or says it is the same result, and the flight's frames written as a .tlog import,
replay and export like an autopilot's.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import struct
import time
from pathlib import Path
from typing import Any

import pytest

from droneswarm.cli.main import main as cli_main
from droneswarm.jobs.fly import FlightJob, FlyRequest
from droneswarm.jobs.replay import ReplayRequest, replay
from droneswarm.logs import FlightLog, export_tum, import_tlog
from droneswarm.logs.info import log_info
from droneswarm.logs.whatif import SAME
from droneswarm.mavlink.framing import frame_length
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.swarm import FleetSpec
from sitl.scenario import scenario_path

NODE_DIR = Path(__file__).resolve().parent / "node"
FAST = ["sim.base_port=0", "sim.speedup=25"]


async def _client(url: str, want: dict[str, int]) -> tuple[int, dict[str, Any], bytes]:
    node = shutil.which("node")
    if node is None or not (NODE_DIR / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        pytest.fail("Node.js and tests/node's npm packages are needed: run `make test`")
    proc = await asyncio.create_subprocess_exec(
        node, str(NODE_DIR / "live_client.mjs"), url, json.dumps(want), "120", cwd=NODE_DIR,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        out, err = await proc.communicate()
    finally:
        if proc.returncode is None:  # cancelled (the test gave up): end the client
            proc.kill()
            await proc.wait()
    assert proc.returncode is not None
    return proc.returncode, json.loads(out or b"{}"), err


def _pymavlink_fixes(path: Path) -> int:
    """GLOBAL_POSITION_INT messages with a position (lat, lon not both 0), as mavutil reads
    the file (the sitl fleet sends GPS_RAW_INT with a 3-D fix throughout)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n = 0
    try:
        while (m := conn.recv_match(type="GLOBAL_POSITION_INT")) is not None:
            n += bool(m.lat or m.lon)
    finally:
        conn.close()
    return n


@pytest.mark.timeout(180)
async def test_live_view_during_a_flight_and_one_clock_in_its_log(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    settings = SwarmSettings().override(FAST)
    req = FlyRequest(FleetSpec(sim=2, scenario=scenario_path("tiny")), settings=settings,
                     logs_root=tmp_path / "logs", name="live", live_port=0)
    job = FlightJob(req)
    tasks: list[asyncio.Task[tuple[int, dict[str, Any], bytes]]] = []

    def started(j: FlightJob, phase: str) -> None:
        if not tasks and j.live is not None:
            assert j.live.host == "127.0.0.1"
            tasks.append(asyncio.ensure_future(_client(
                j.live.url, {"/drone/1/fix": 3, "/drone/2/fix": 3, "/swarm/landmarks": 1})))

    job.on_phase_started = started
    t0_us = time.time_ns() // 1000
    r = await job.run()
    t1_us = time.time_ns() // 1000
    assert tasks, "the flight never started a phase"
    code, res, err = await asyncio.wait_for(tasks[0], timeout=10)
    assert code == 0, (res, err)
    got = res["got"]
    assert got["/drone/1/fix"]["schemaName"] == "foxglove.LocationFix"
    assert got["/swarm/landmarks"]["schemaName"] == "foxglove.SceneUpdate"
    assert t0_us * 1000 <= int(got["/drone/1/fix"]["firstLogTimeNs"]) <= t1_us * 1000

    # the flight's MCAP spans only the flight: every message on the Unix receipt clock
    info = log_info(r.log_path)
    assert info.state == "complete" and info.off_clock == 0
    assert info.start_us is not None and info.end_us is not None
    assert t0_us <= info.start_us and info.end_us <= t1_us
    counts = {c.topic: c.message_count for c in info.channels}
    assert counts["/swarm/world_final"] == 1 and counts.get("/drone/1/detections", 0) > 0
    with FlightLog(r.log_path) as log:
        assert log.world_at(log.duration_s) is not None
        det = next(iter(log.messages(["/drone/1/detections"])))
        assert det.decoded["time_us"] < 10**15 <= det.time_us  # vehicle time in the message
    assert cli_main(["logs", "info", str(r.log_path)]) == 0
    assert "duration" in capsys.readouterr().out
    # the world-frame trajectory against the simulator's truth, as evo_ape compares them
    from evo.core import metrics, sync
    from evo.tools import file_interface

    with FlightLog(r.log_path) as log:
        ex = export_tum(log, tmp_path / "flight-tum")
    truth = file_interface.read_tum_trajectory_file(str(ex.files["drone1_truth"]))
    est = file_interface.read_tum_trajectory_file(str(ex.files["drone1_world"]))
    truth, est = sync.associate_trajectories(truth, est, max_diff=0.3)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((truth, est))
    assert truth.num_poses > 10 and ape.get_statistic(metrics.StatisticsType.rmse) < 3.0

    # a what-if replay prints what changed (or that nothing did)
    other = await replay(ReplayRequest(log=r.log_path, logs_root=tmp_path / "replays",
                                       overrides=("fusion.gate_confidence=0.9",)))
    assert other.what_if and other.what_if_diff is not None
    text = str(other)
    assert "setting fusion.gate_confidence:" in text
    assert (SAME in text) == other.what_if_diff.same_result
    assert other.out_log.parent == tmp_path / "replays"

    # the flight as a .tlog (a log we generated, not one of the public ones): it imports,
    # with a fix per GLOBAL_POSITION_INT, transforms, and it replays and exports
    tlog = tmp_path / "flight.tlog"
    with FlightLog(r.log_path) as log:
        rx = [f for f in log.raw_frames() if f.direction == "rx"]
        n_fix_live = sum(1 for _ in log.messages(["/drone/1/fix", "/drone/2/fix"]))
    records = []
    for f in rx:  # one record per frame (a datagram may hold several)
        i = 0
        while i < len(f.data) and (n := frame_length(f.data, i)):
            records.append(struct.pack(">Q", f.time_us) + f.data[i:i + n])
            i += n
    tlog.write_bytes(b"".join(records))
    imp = import_tlog(tlog, tmp_path / "flight-import.mcap")
    assert imp.frames == len(records) and imp.bad_frames == 0
    with_fix = _pymavlink_fixes(tlog)  # an independent reading of the same file
    assert imp.location_fixes == with_fix >= n_fix_live and imp.frame_transforms > 0
    # no versions recorded: its progress is the share of the log's time replayed
    import droneswarm.jobs.replay as replay_job

    seen: list[tuple[float, str]] = []
    with pytest.MonkeyPatch.context() as m:
        m.setattr(replay_job, "_PROGRESS_EVERY_S", 0.005)
        again = await replay(ReplayRequest(log=imp.out, logs_root=tmp_path / "replays"),
                             lambda f, what: seen.append((f, what)))
    assert again.stats.frames == imp.frames and "imported_from" in again.ignored_settings
    fracs = [f for f, _ in seen]
    assert seen[-1] == (1.0, "done") and fracs == sorted(fracs) and 0.0 <= fracs[0]
    assert any(what.endswith(" s replayed") and 0 < f < 1 for f, what in seen), seen[:5]
    with FlightLog(imp.out) as log:
        ex = export_tum(log, tmp_path / "tum")
    assert ex.rows["drone1_world"] > 0 and not ex.warnings
