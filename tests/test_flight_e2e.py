"""The main job end to end on the bundled sitl fleet, and its replay, bit for bit.

The tiny scenario (two GPS drones, three tags) flies the whole `droneswarm fly` job in
seconds: survey, fuse, merge, revisit, final world, files; then `replay` of its log must
reproduce the recorded final world model exactly, and a what-if replay must write a new
log beside it. The default scenario (4 drones, a confident liar, GPS-denied drones, 10%
loss) runs once to check the liar is flagged and fusion beats every single drone.
"""

from __future__ import annotations

import base64
import contextlib
import json
import socket
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from droneswarm.errors import ConfigError
from droneswarm.jobs.fly import FlightResult, FlyRequest, fly
from droneswarm.jobs.replay import ReplayRequest, ReplayResult, replay
from droneswarm.logs import FlightLog
from droneswarm.logs.inputcodec import TOPIC_INPUTS
from droneswarm.mavlink.dialect import load_dialect
from droneswarm.missions.formats import read_plan
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.swarm import FleetSpec
from sitl.scenario import scenario_path

FAST = ["sim.base_port=0", "sim.speedup=25"]


async def _fly(tmp_path: Path, scenario: str, sim: int, extra: list[str] | None = None
               ) -> FlightResult:
    settings = SwarmSettings().override(FAST + (extra or []))
    req = FlyRequest(FleetSpec(sim=sim, scenario=scenario_path(scenario)), settings=settings,
                     logs_root=tmp_path / "logs", name="test")
    return await fly(req)


def _rewrite(src: Path, dst: Path, edit: Callable[[int, bytes], bytes | None]) -> Path:
    """A copy of log `src` with each /swarm/inputs message i replaced by edit(i, data)
    (None: left out), everything else as it was."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as f_in, dst.open("wb") as f_out:
        reader, w = make_reader(f_in), Writer(f_out)
        w.start(profile="", library="droneswarm tests")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        i = 0
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding,
                                                       schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding,
                    schemas.get(channel.schema_id, 0), dict(channel.metadata))
            data: bytes | None = msg.data
            if channel.topic == TOPIC_INPUTS:
                data, i = edit(i, msg.data), i + 1
            if data is not None:
                w.add_message(channels[channel.id], msg.log_time, data, msg.publish_time,
                              msg.sequence)
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, dict(meta.metadata))
        for att in reader.iter_attachments():
            w.add_attachment(att.create_time, att.log_time, att.name, att.media_type,
                             att.data)
        w.finish()
    return dst


async def _fast_replays_from_the_recorded_inputs(log: Path, fast: ReplayResult,
                                                 tmp_path: Path) -> None:
    """--fast rebuilt every version from the log's /swarm/inputs, not from its frames; its
    own log replays --fast in turn; inputs that lie are caught by the versions' digests,
    damaged or missing ones send the replay back to the frames, saying why."""
    assert fast.from_inputs and fast.events_folded > 1000 and fast.inputs_note == ""
    assert "from /swarm/inputs (no MAVLink parsed again)" in str(fast)
    again = await replay(ReplayRequest(log=fast.out_log, logs_root=tmp_path / "replays",
                                       reuse_merges=True))
    assert again.from_inputs and again.reproduced is True, again.difference
    assert again.versions_checked == fast.versions_checked and again.merges_solved == 0
    assert again.events_folded == fast.events_folded
    # a what-if on fusion is rebuilt from the recorded events too; one on the adapter,
    # which decides the events, goes back to the frames
    what = await replay(ReplayRequest(log=log, logs_root=tmp_path / "replays",
                                      reuse_merges=True,
                                      overrides=("fusion.gate_confidence=0.9",)))
    assert what.what_if and what.from_inputs and what.what_if_diff is not None
    assert what.versions_checked == fast.versions_checked
    frames = await replay(ReplayRequest(log=log, logs_root=tmp_path / "replays",
                                        reuse_merges=True,
                                        overrides=("adapter.heartbeat_timeout_s=4",)))
    assert frames.what_if and not frames.from_inputs
    assert frames.inputs_note.startswith("a what-if on the adapter settings")
    # a key given asks for the signatures: the frames, verified with it
    key = log.parent / "keys" / "fleet.key"
    assert key.exists()
    signed = await replay(ReplayRequest(log=log, logs_root=tmp_path / "replays",
                                        reuse_merges=True, signing_key=key))
    assert not signed.from_inputs and signed.reproduced is True, signed.difference
    assert signed.inputs_note.startswith("--signing-key asks for the frames' signatures")

    def moved(i: int, data: bytes) -> bytes:  # one tag sighting 1 cm off, well formed
        doc = json.loads(data)
        for _s, _start, block in doc["drones"]:
            obs = block["classes"].get("2")  # Observation: position_local_m is float column 0
            if obs is not None and obs["x"][0] == ["tag"] and not done:
                f = np.frombuffer(base64.b64decode(obs["f"]), "<f8").copy()
                f[0] += 0.01
                obs["f"] = base64.b64encode(f.tobytes()).decode()
                done.append(True)
        return json.dumps(doc).encode()

    done: list[bool] = []
    forged = _rewrite(log, tmp_path / "forged.mcap", moved)
    lied = await replay(ReplayRequest(log=forged, logs_root=tmp_path / "replays",
                                      reuse_merges=True))
    assert lied.from_inputs and lied.reproduced is False and lied.versions_differ
    assert "DIFFER" in str(lied)
    # a message that does not read sends --fast back to the frames, which are intact
    def damaged(i: int, data: bytes) -> bytes:  # message 4's first block damaged
        doc = json.loads(data)
        if i == 3:
            doc["drones"][0][2]["order"] = "not base64!"
        return json.dumps(doc).encode()

    broken = _rewrite(log, tmp_path / "broken.mcap", damaged)
    fell = await replay(ReplayRequest(log=broken, logs_root=tmp_path / "replays",
                                      reuse_merges=True))
    assert not fell.from_inputs and fell.reproduced is True, fell.difference
    assert fell.inputs_note.startswith("message 4 on /swarm/inputs: drone ")
    assert "the events' order is not base64" in fell.inputs_note
    assert "recorded world inputs not used: message 4" in str(fell)
    # a log written before the channel existed: the same, said so
    older = _rewrite(log, tmp_path / "older.mcap", lambda i, d: None)
    old = await replay(ReplayRequest(log=older, logs_root=tmp_path / "replays",
                                     reuse_merges=True))
    assert not old.from_inputs and old.reproduced is True, old.difference
    assert "has no /swarm/inputs" in old.inputs_note
    # a log cut short of its final events: the frames again (the last message left out)
    n = sum(1 for _ in _inputs_messages(log))
    short = _rewrite(log, tmp_path / "short.mcap", lambda i, d: None if i == n - 1 else d)
    cut = await replay(ReplayRequest(log=short, logs_root=tmp_path / "replays",
                                     reuse_merges=True))
    assert not cut.from_inputs and "a log cut short?" in cut.inputs_note


def _inputs_messages(log: Path) -> list[bytes]:
    with FlightLog(log) as f:
        return [m.data for m in f.messages([TOPIC_INPUTS])]


@pytest.mark.timeout(180)
async def test_tiny_flight_then_replay_bit_identical(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as qgc:  # a listening ground station
        qgc.bind(("127.0.0.1", 0))
        qgc.setblocking(False)
        push = json.dumps([f"127.0.0.1:{qgc.getsockname()[1]}"])
        r = await _fly(tmp_path, "tiny", 2, [f"sim.push_to={push}"])
        heard = set()
        mav = load_dialect().MAVLink(None)
        with contextlib.suppress(BlockingIOError):
            while True:
                for msg in mav.parse_buffer(qgc.recv(65536)) or []:
                    heard.add(msg.get_srcSystem())
    assert heard == {1, 2}  # --push-to: both vehicles talk to it unasked
    w = r.build.world
    assert sorted(w.landmarks) == [0, 1, 2]
    for row in r.summary.landmarks:
        assert row.error_m is not None and row.error_m < 0.5, row
    assert not w.faulty_drones
    assert [p.name for p in r.phases][0] == "survey"
    assert r.log_path.exists() and (r.run_dir / "map.png").stat().st_size > 10_000
    plans = sorted((r.run_dir / "missions" / "survey").glob("drone_*.plan"))
    assert len(plans) == 2 and read_plan(plans[0]).items
    config = json.loads((r.run_dir / "config.json").read_text())
    assert config["sim"]["speedup"] == 25.0
    assert config["survey"]["alt_m"] == 15.0  # the scenario's survey, as it flew
    # replay with the recorded settings: the same final world model, bit for bit; its
    # progress counts the versions rebuilt
    import droneswarm.jobs.replay as replay_job

    seen: list[tuple[float, str]] = []
    with monkeypatch.context() as m:
        m.setattr(replay_job, "_PROGRESS_EVERY_S", 0.005)
        same = await replay(ReplayRequest(log=r.log_path, logs_root=tmp_path / "replays"),
                            lambda f, what: seen.append((f, what)))
    fracs = [f for f, _ in seen]
    assert seen[-1] == (1.0, "done") and fracs == sorted(fracs)
    assert ("the final world model" in dict((w, f) for f, w in seen))
    assert sum("world version" in w for _, w in seen) >= 3, seen
    assert same.reproduced is True, same.difference
    # ... and every world version the flight published, at its recorded cut
    assert same.versions_recorded > 10 and same.versions_checked == same.versions_recorded
    assert same.versions_differ == () and same.version_problems == ()
    assert "every world version reproduced bit for bit" in str(same)
    assert same.out_log.exists() and same.out_log != r.log_path
    for tag_id, lm in w.landmarks.items():
        assert np.array_equal(same.build.world.landmarks[tag_id].position_m, lm.position_m)
    assert same.merges_reused == 0 and same.merges_solved >= 2  # every merge solved again
    # --fast: the recorded merges whose inputs match are reused, the rest rebuilt as above
    fast = await replay(ReplayRequest(log=r.log_path, logs_root=tmp_path / "replays",
                                      reuse_merges=True))
    assert fast.reproduced is True, fast.difference
    assert fast.versions_checked == same.versions_checked and fast.versions_differ == ()
    assert fast.merges_reused >= 2 and fast.merges_solved <= 1  # one may end unlogged
    assert "reused from the log" in str(fast)
    await _fast_replays_from_the_recorded_inputs(r.log_path, fast, tmp_path)
    # a recorded merge that lies (same key, another answer) shows in the versions rebuilt
    # from it: reported, not reproduced
    def forged(doc: dict, path: object = "") -> tuple:  # type: ignore[type-arg]
        return (str(doc["key"]), (None, "map merge failed: forged"))

    with monkeypatch.context() as m:
        m.setattr(replay_job, "merge_from_json", forged)
        lied = await replay(ReplayRequest(log=r.log_path, logs_root=tmp_path / "replays",
                                          reuse_merges=True))
    assert lied.reproduced is False and lied.versions_differ
    assert "DIFFER" in str(lied)
    # a what-if: other settings, a new log, the old one untouched
    before = r.log_path.read_bytes()
    other = await replay(ReplayRequest(log=r.log_path, logs_root=tmp_path / "replays",
                                       overrides=("fusion.gate_confidence=0.9",)))
    assert other.what_if and other.reproduced is None
    assert other.out_log not in (r.log_path, same.out_log)
    assert r.log_path.read_bytes() == before
    # a version that cannot be rebuilt (say, the merge process died) ends the replay at
    # once with a reason naming it, not after the 600 s wait for the rest
    from droneswarm.world.stream import WorldStream, WorldStreamError

    step = WorldStream.step

    def broken(self: WorldStream, inputs: object, *, version: int, **kw: bool) -> object:
        if version == 4:
            raise WorldStreamError("the merge process died")
        return step(self, inputs, version=version, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(WorldStream, "step", broken)
    bad = await replay(ReplayRequest(log=r.log_path, logs_root=tmp_path / "replays"))
    assert bad.reproduced is False
    assert bad.version_problems == (
        "version 4: could not be rebuilt: WorldStreamError: the merge process died",)
    assert "version 4: could not be rebuilt" in str(bad)
    assert bad.wall_s < 60


async def test_unknown_config_key_is_refused_before_flying(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="gate_confidense"):
        SwarmSettings().override(["fusion.gate_confidense=0.9"])
    with pytest.raises(Exception, match="has 2 vehicles"):
        await _fly(tmp_path, "tiny", 5)


@pytest.mark.timeout(300)
async def test_default_scenario_flags_the_liar_and_fusion_wins(tmp_path: Path) -> None:
    r = await _fly(tmp_path, "default", 4, ["fly.revisit=false"])
    w = r.build.world
    assert w.faulty_drones == [2], [(d.sysid, d.fault_evidence) for d in w.drones.values()]
    assert len(w.landmarks) >= 10
    assert all(d.frame_known for d in w.drones.values())
    # The fused map against each honest drone's own, on the tags that drone saw. Over all
    # of them the fusion must not lose: 0.96-0.99 in six recorded runs of this test's
    # flight, 0.45-1.02 rebuilt offline from 20 demo seeds. Per drone, one run's margin is
    # noise: drone 1 sees tag 1 four to six times from afar (claimed sigma 20-25 cm) and
    # its own estimate is 6-24 cm off; fused with the GPS-denied drones' looks it is
    # 8-18 cm off, and drone 1's five-tag RMS went from 7.5 to 9.6 cm in one run (6.2 to
    # 6.9 in another). Issue 13's "never worse than any drone's own" is a bench figure
    # (bench/demo_seeds.py, missed in some seeds); what this catches is a drone's map made
    # clearly worse: more than 5 cm RMS, against the liar's 3 m.
    solo = r.summary.solo
    assert {s.sysid for s in solo} == {1, 3, 4}
    own = np.concatenate([[t.own_error_m for t in s.tags] for s in solo])
    fused = np.concatenate([[t.fused_error_m for t in s.tags] for s in solo])
    assert np.sqrt(np.mean(fused**2)) <= 1.10 * np.sqrt(np.mean(own**2)), solo
    for s in solo:
        assert s.fused_rms_m <= s.solo_rms_m + 0.05, s
    # no tag is dragged toward the liar's (about 3 m) bias; how far the GPS-denied drones'
    # alignment leaves their tags varies from run to run (0.3 to 1.5 m seen)
    errors = [row.error_m for row in r.summary.landmarks if row.error_m is not None]
    assert len(errors) >= 10 and max(errors) < 2.0


@pytest.mark.timeout(180)
async def test_lost_drone_region_is_replanned_to_the_rest(tmp_path: Path) -> None:
    from droneswarm.cli.display import QuietDisplay
    from droneswarm.jobs.fly import FlightJob

    settings = SwarmSettings().override(FAST + [
        "adapter.heartbeat_timeout_s=1.0", "fly.link_lost_replan_s=2.0", "fly.revisit=false"])
    req = FlyRequest(FleetSpec(sim=2, scenario=scenario_path("tiny")), settings=settings,
                     logs_root=tmp_path / "logs", name="lost")
    job = FlightJob(req, QuietDisplay())

    def cut_drone_2(j: FlightJob, phase: str) -> None:
        if phase == "survey":
            j.swarm.fleet.vehicle(2).kill_link()  # out of radio range as the survey starts

    job.on_phase_started = cut_drone_2
    r = await job.run()
    names = [p.name for p in r.phases]
    assert names[:2] == ["survey", "survey re-plan for drone 2"], names
    assert r.phases[1].drones == (1,)
    assert any("drone 2 could not start" in w or "drone 2 lost its link" in w for w in r.warnings)
    assert not r.build.world.drones[2].link_ok
    assert len(r.build.world.landmarks) >= 2
    assert (r.run_dir / "missions" / "replan-2" / "drone_1.plan").exists()


@pytest.mark.timeout(180)
async def test_two_lost_drones_both_regions_are_replanned(tmp_path: Path) -> None:
    """Two drones out as the survey starts: each one's strip goes to the one left (the
    second used to be looked up in the first re-plan: 'drone 3 had no survey region')."""
    from droneswarm.cli.display import QuietDisplay
    from droneswarm.jobs.fly import FlightJob

    settings = SwarmSettings().override(FAST + [
        "adapter.heartbeat_timeout_s=1.0", "fly.link_lost_replan_s=2.0", "fly.revisit=false"])
    three = json.loads(scenario_path("tiny").read_text())
    three["vehicles"].append({"sysid": 3, "start_ned_m": [0.0, 10.0, 0.0]})
    (tmp_path / "three.json").write_text(json.dumps(three))
    req = FlyRequest(FleetSpec(sim=3, scenario=tmp_path / "three.json"), settings=settings,
                     logs_root=tmp_path / "logs", name="lost2")
    job = FlightJob(req, QuietDisplay())

    def cut_drones(j: FlightJob, phase: str) -> None:
        if phase == "survey":
            j.swarm.fleet.vehicle(2).kill_link()
            j.swarm.fleet.vehicle(3).kill_link()

    job.on_phase_started = cut_drones
    r = await job.run()
    names = [p.name for p in r.phases]
    assert names[:3] == ["survey", "survey re-plan for drone 2",
                         "survey re-plan for drone 3"], names
    assert r.phases[1].drones == (1,) and r.phases[2].drones == (1,)
    for s in (2, 3):
        assert (r.run_dir / "missions" / f"replan-{s}" / "drone_1.plan").exists()
