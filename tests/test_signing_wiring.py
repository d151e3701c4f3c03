"""Link security in the top layer: `droneswarm keys new`, the --signing-key flags, the demo
flying signed by default, and SecurityEvents reaching the world model and the MCAP log.

Sockets: loopback only. Waits are on link input with timeouts, never sleeps."""

from __future__ import annotations

import stat
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent / "mavlink"))
from mav_attacker import Peer, eventually  # noqa: E402
from mav_fake_vehicle import D, FakeVehicle  # noqa: E402

from droneswarm.cli.fly import request_of  # noqa: E402
from droneswarm.cli.main import build_parser, main  # noqa: E402
from droneswarm.logs import FlightLog, FlightRecorder  # noqa: E402
from droneswarm.logs.worldcodec import world_from_json, world_to_json  # noqa: E402
from droneswarm.mavlink.adapter import AdapterConfig  # noqa: E402
from droneswarm.mavlink.keys import load_key_file, new_key_file  # noqa: E402
from droneswarm.settings import SwarmSettings  # noqa: E402
from droneswarm.swarm.supervisor import TOPIC_SECURITY, SwarmSupervisor  # noqa: E402
from droneswarm.swarm.swarm import FleetSpec, Swarm  # noqa: E402

TINY = Path(__file__).resolve().parent.parent / "sitl" / "scenarios" / "tiny.json"


def test_keys_new_command(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "fleet.key"
    assert main(["keys", "new", str(path)]) == 0
    out = capsys.readouterr().out
    kf = load_key_file(path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert f"--signing-key-hex {kf.key_hex}" in out and kf.mavproxy_setup in out
    assert main(["keys", "new", str(path)]) == 2  # never replaces a key silently
    assert "already there" in capsys.readouterr().err
    assert load_key_file(path).key == kf.key


def test_fly_flags_set_the_signing_settings(tmp_path) -> None:  # type: ignore[no-untyped-def]
    key = tmp_path / "123"  # a file name that is also a JSON number stays a path
    args = build_parser().parse_args(["fly", "--signing-key", str(key)])
    assert request_of(args).settings.signing.key_file == str(key)
    args = build_parser().parse_args(["fly", "--no-signing"])
    s = request_of(args).settings.signing
    assert s.sim is False and s.key_file == ""
    assert SwarmSettings().signing.sim is True  # the demo flies signed by default


async def test_the_bundled_fleet_flies_signed_with_a_key_made_for_the_run(tmp_path) -> None:  # type: ignore[no-untyped-def]
    keys = tmp_path / "run" / "keys"
    async with Swarm(FleetSpec(sim=1, scenario=TINY), keys_dir=keys) as sw:
        await sw.sup.wait_for_drones(1, timeout_s=10)
        kf = load_key_file(keys / "fleet.key")  # 0600, loadable
        assert sw.settings.signing.key_file == str(kf.path)  # recorded for the replay
        assert sw.signing.config is not None and sw.signing.config.key == kf.key
        assert all(sw.fleet.vehicle(s).signing for s in sw.fleet.sysids)
        link = next(iter(sw.sup.links.values()))
        assert link.signing and link.stats.frames > 0
        assert link.stats.unsigned_dropped == 0 and link.stats.bad_signature_dropped == 0


async def test_no_signing_flies_unsigned_and_says_so(tmp_path, caplog) -> None:  # type: ignore[no-untyped-def]
    settings = SwarmSettings().override(["signing.sim=false"])
    status: list[str] = []
    async with Swarm(FleetSpec(sim=1, scenario=TINY), settings, keys_dir=tmp_path,
                     on_status=status.append) as sw:
        await sw.sup.wait_for_drones(1, timeout_s=10)
        assert sw.signing.config is None and not (tmp_path / "fleet.key").exists()
    loud = [m for m in status if "signing is OFF" in m]
    assert len(loud) == 1 and loud[0].startswith("WARNING")
    assert sum("signing is OFF" in r.message for r in caplog.records) == 1  # once, all links


async def test_a_given_key_file_signs_the_fleet(tmp_path) -> None:  # type: ignore[no-untyped-def]
    kf = new_key_file(tmp_path / "mine.key")
    settings = SwarmSettings().override([f'signing.key_file="{kf.path}"'])
    async with Swarm(FleetSpec(sim=1, scenario=TINY), settings, keys_dir=tmp_path / "k") as sw:
        await sw.sup.wait_for_drones(1, timeout_s=10)
        assert sw.signing.config is not None and sw.signing.config.key == kf.key
        assert sw.signing.config.state_path == kf.state_path
        assert not (tmp_path / "k").exists()  # no run key was made
    assert kf.state_path.exists()  # stream timestamps kept beside the key


async def test_spoofed_sysid_shows_in_the_world_model_and_the_log(tmp_path) -> None:  # type: ignore[no-untyped-def]
    url = "udpin://127.0.0.1:0"
    path = tmp_path / "flight.mcap"
    with FlightRecorder(path, config=SwarmSettings().as_dict()) as rec:
        async with (
            FakeVehicle([1]) as fv,
            SwarmSupervisor([url], recorder=rec,
                            adapter=AdapterConfig(request_streams=False)) as sup,
            Peer() as spoofer,
        ):
            link = sup.links[url]
            fv.peers.append(("127.0.0.1", link.local_port))
            await sup.wait_for_drones(1, timeout_s=5)
            mav = D.MAVLink(None, srcSystem=1, srcComponent=1)
            ack = D.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190).pack(mav)
            for _ in range(20):
                spoofer.sendto(ack, link.local_port)
            await eventually(lambda: link.stats.spoofed_dropped == 20, link)
            await eventually(
                lambda: dict(sup.records[1].status.security).get("spoofed_peer", 0) >= 1, link)
            build = await sup.build_now()
            counts = dict(build.world.drones[1].security)
            assert 1 <= counts["spoofed_peer"] <= 20
            assert build.world.drones[1].security_refused == counts["spoofed_peer"]
            back = world_from_json(world_to_json(build.world))  # as the log holds it
            assert back.drones[1].security == build.world.drones[1].security
    with FlightLog(path) as fl:
        events = [m.decoded for m in fl.messages([TOPIC_SECURITY])]
        logs = [m.decoded for m in fl.messages(["/events"])]
    assert events and all(e["reason"] == "spoofed_peer" and e["sysid"] == 1 for e in events)
    assert events[0]["count"] == 1 and str(spoofer.addr[1]) in events[0]["detail"]
    assert any("spoofed_peer" in m.get("message", "") for m in logs)
    assert any("signing is OFF" in m.get("message", "") for m in logs)


@pytest.mark.parametrize("flag", ["--signing-key"])
def test_mission_scripts_take_the_key_flag(flag: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "missions"))
    import _common

    args = _common.script_parser(None).parse_args([flag, str(tmp_path / "k")])
    assert args.signing_key == tmp_path / "k"


async def test_replay_verifies_with_the_recorded_key_or_the_given_one(tmp_path, caplog) -> None:  # type: ignore[no-untyped-def]
    from droneswarm.jobs.replay import ReplayRequest, _replay_key

    kf = new_key_file(tmp_path / "run.key")
    recorded = SwarmSettings().override([f'signing.key_file="{kf.path}"'])
    req = ReplayRequest(log=tmp_path / "f.mcap")
    assert await _replay_key(req, recorded) == kf.key
    other = new_key_file(tmp_path / "other.key")
    given = ReplayRequest(log=tmp_path / "f.mcap", signing_key=other.path)
    assert await _replay_key(given, recorded) == other.key
    assert await _replay_key(req, SwarmSettings()) is None  # an unsigned flight
    kf.path.unlink()
    assert await _replay_key(req, recorded) is None
    assert "replayed without verifying" in caplog.text


def test_live_table_shows_refused_frames_per_drone() -> None:
    import numpy as np
    from rich.console import Console

    from droneswarm.cli.display import fleet_table
    from droneswarm.geo import GeoOrigin
    from droneswarm.world import DroneEstimate, WorldModel

    def drone(sysid: int, security: tuple[tuple[str, int], ...]) -> DroneEstimate:
        return DroneEstimate(sysid, 0, np.zeros(3), 0.0, np.eye(4), True, 90.0, "AUTO", True,
                             True, security=security)

    world = WorldModel(1, 0, GeoOrigin(0, 0, 0), drones={
        1: drone(1, (("bad_signature", 7), ("crc", 3), ("spoofed_peer", 2))),
        2: drone(2, ())})  # fmt: skip
    assert world.drones[1].security_refused == 9  # CRC errors are noise, not refusals
    console = Console(width=200, record=True)
    console.print(fleet_table(world))
    text = console.export_text()
    rows = {line.split()[1]: line for line in text.splitlines() if line.count("│") > 5}
    assert "refused" in text and rows["1"].rstrip(" │").endswith("9")
    assert rows["2"].rstrip(" │").endswith("0")
