"""The runnable scripts in missions/ against the bundled sitl fleet (tiny scenario).

Each script's `async def main(argv) -> int` runs in the test's event loop with its own
in-process SimFleet on ephemeral ports, at a high speed-up; the tests read what it
printed (ground-truth lines included) and its exit code.
"""

from __future__ import annotations

import asyncio
import importlib.util
import json
import re
import sys
import time
import types
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from sitl.fleet import SimFleet
from sitl.scenario import load_scenario, scenario_path

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
FAST = ["--scenario", str(scenario_path("tiny")), "--base-port", "0", "--timeout", "90"]


@pytest.fixture
def script(monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    monkeypatch.syspath_prepend(str(MISSIONS))  # the scripts import _common beside them

    def load(name: str) -> ModuleType:
        spec = importlib.util.spec_from_file_location(f"mission_script_{name}",
                                                      MISSIONS / f"{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, spec.name, module)  # dataclasses look it up
        spec.loader.exec_module(module)
        return module

    return load


async def _run(script, capsys: pytest.CaptureFixture[str], name: str,  # type: ignore[no-untyped-def]
               *extra: str) -> tuple[int, str, str]:
    t0 = time.monotonic()
    rc = await script(name).main([*FAST, *extra])
    out, err = capsys.readouterr()
    print(f"{name}: {time.monotonic() - t0:.1f} s wall")
    return rc, out, err


def _completed(out: str, phase: str) -> dict[int, tuple[int, int]]:
    """sysid -> (item, total) from 'PHASE: drone S got to item R/T and landed (completed)'."""
    line = rf"^{phase}: drone (\d+) got to item (\d+)/(\d+) and landed \((\w+)\)$"
    found = re.findall(line, out, re.M)
    return {int(s): (int(r), int(t)) for s, r, t, state in found if state == "completed"}


@pytest.mark.timeout(120)
async def test_survey_flies_every_drone_to_its_last_item(script, capsys) -> None:  # type: ignore[no-untyped-def]
    rc, out, err = await _run(script, capsys, "survey", "--speedup", "25")
    assert rc == 0, err
    done = _completed(out, "survey")
    assert sorted(done) == [1, 2], out
    assert all(r == t and t >= 3 for r, t in done.values()), out
    assert re.search(r"^survey: 3 landmarks", out, re.M), out
    worst = re.findall(r"^survey: landmark error vs truth: median [\d.]+ m, max ([\d.]+) m$",
                       out, re.M)
    assert worst and float(worst[0]) < 0.5, out


@pytest.mark.timeout(120)
async def test_revisit_surveys_first_then_passes_over_the_planned_tags(script, capsys  # type: ignore[no-untyped-def]
                                                                       ) -> None:
    rc, out, err = await _run(script, capsys, "revisit", "--speedup", "25")
    assert rc == 0, err
    assert "surveying first (0 landmarks known)" in out
    assert sorted(_completed(out, "survey")) == [1, 2], out
    planned = re.findall(r"^revisit: drone (\d+) planned tags \[([\d, ]+)\]$", out, re.M)
    assert planned, out
    assert sorted(int(s) for s, _ in planned) == sorted(_completed(out, "revisit")), out
    tags = sorted(int(t) for _, ts in planned for t in ts.split(","))
    line = r"^revisit:   tag (\d+) \(drone \d+\): sigma .* closest pass ([\d.]+) m$"
    passes = {int(t): float(d) for t, d in re.findall(line, out, re.M)}
    assert sorted(passes) == tags == [0, 1, 2], out
    assert max(passes.values()) < 1.5, passes


@pytest.mark.timeout(120)
async def test_intercept_arrives_near_the_true_target(script, capsys, tmp_path: Path  # type: ignore[no-untyped-def]
                                                      ) -> None:
    slow = json.loads(scenario_path("tiny").read_text())  # tiny's target leaves the fence
    slow["targets"][0]["velocity_ned_mps"] = [0.15, 0.15, 0.0]  # after ~100 s: this one stays
    path = tmp_path / "slow_target.json"
    path.write_text(json.dumps(slow))
    rc, out, err = await _run(script, capsys, "intercept", "--speedup", "10",
                              "--scenario", str(path))
    assert rc == 0, out + err
    chasers = re.findall(r"^intercept: drone (\d+) -> target 1, ", out, re.M)
    assert len(chasers) == 1, out  # one target, one drone assigned
    chaser = int(chasers[0])
    assert re.search(rf"^intercept: drone {chaser} over target 1 by its estimate", out, re.M), out
    miss = re.findall(rf"^intercept: drone {chaser} arrived ([\d.]+) m from target 1 \(true",
                      out, re.M)
    assert miss and float(miss[0]) <= 3.0, out
    sent = re.findall(rf"^intercept: drone {chaser}: (\d+) re-aims accepted, 0 not; back on "
                      r"the ground( \(\d+ replaced unanswered by a newer aim\))?$", out, re.M)
    assert sent and int(sent[0][0]) >= 2, out  # re-aimed on the way, and came home
    assert sorted(_completed(out, "survey")) == [3 - chaser], out  # the other one finished


@pytest.mark.timeout(120)
async def test_intercept_that_does_not_arrive_exits_2_saying_why(script, capsys) -> None:  # type: ignore[no-untyped-def]
    rc, out, err = await _run(script, capsys, "intercept", "--speedup", "10",
                              "--arrive-m", "0.001", "--chase-budget-s", "3")
    assert rc == 2, out + err
    assert re.search(r"intercept: error: intercept failed: drone \d+ did not reach target 1 "
                     r"within 3 s \(closest estimate [\d.]+ m\)", err), err
    assert "back on the ground" in out  # sent home all the same


@pytest.mark.timeout(120)
async def test_intercept_with_no_frame_good_enough_for_the_radius_exits_2_saying_why(  # type: ignore[no-untyped-def]
        script, capsys) -> None:
    """A 5 cm radius: even a GPS frame's 3 sigma (9 cm) could put the chaser outside it,
    so no drone is sent, and the script says why instead of claiming an intercept."""
    rc, out, err = await _run(script, capsys, "intercept", "--speedup", "10",
                              "--intercept-radius-m", "0.05")
    assert rc == 2, out + err
    assert re.search(r"^intercept: drone \d+ may not chase: frame sigma [\d.]+ m: 3 sigma "
                     r">= 0.05 m", out, re.M), out + err
    assert "no drone may chase: none is trusted with a frame known well enough" in err, err


class _FakeSwarm:
    """reposition() answers when the test says: accept, refuse, or never (a lost ACK)."""

    def __init__(self) -> None:
        self.calls: list[tuple[np.ndarray, asyncio.Future[object]]] = []

    def rules(self):  # type: ignore[no-untyped-def]
        return types.SimpleNamespace(geofence_ned_m=None)

    async def reposition(self, sysid: int, aim_m: np.ndarray, build: object,
                         speed_mps: float) -> object:
        fut: asyncio.Future[object] = asyncio.get_running_loop().create_future()
        self.calls.append((aim_m, fut))
        return await fut


async def _settle() -> None:
    for _ in range(3):
        await asyncio.sleep(0)  # let the command task run to its await / finish


async def test_a_re_aim_waits_for_a_due_ack_and_replaces_an_overdue_one(script) -> None:  # type: ignore[no-untyped-def]
    from droneswarm.missions import MissionValidationError
    from droneswarm.missions.errors import PlanningError
    mod = script("intercept")
    fake = _FakeSwarm()
    aims = mod.LatestAim(fake, 3, 8.0, ack_wait_us=500_000)
    assert aims.send(np.array([1.0, 0.0, -20.0]), None, 1_000_000)
    await _settle()
    assert not aims.send(np.array([2.0, 0.0, -20.0]), None, 1_200_000)  # its ACK is due
    assert len(fake.calls) == 1
    assert aims.send(np.array([3.0, 0.0, -20.0]), None, 1_600_000)  # overdue: replaced
    await _settle()
    assert fake.calls[0][1].cancelled() and aims.replaced == 1 and len(fake.calls) == 2
    fake.calls[1][1].set_result("ack")
    await _settle()
    aims.collect()
    assert aims.accepted == 1 and aims.task is None
    assert aims.send(np.array([4.0, 0.0, -20.0]), None, 1_700_000)
    await _settle()
    fake.calls[2][1].set_exception(PlanningError("denied"))  # a droneswarm error: counted
    await _settle()
    aims.collect()
    assert aims.refused == 1 and aims.accepted == 1
    assert aims.send(np.array([5.0, 0.0, -20.0]), None, 1_800_000)
    await _settle()
    fake.calls[3][1].set_exception(MissionValidationError("outside the fence"))
    await _settle()
    with pytest.raises(MissionValidationError):  # outside the rules: the run stops
        aims.collect()
    assert aims.send(np.array([6.0, 0.0, -20.0]), None, 1_900_000)
    await _settle()
    await aims.aclose()  # the one in flight is given up and counted
    assert aims.replaced == 2 and fake.calls[4][1].cancelled()


@pytest.mark.timeout(120)
async def test_survey_over_connect_urls_like_real_vehicles(script, capsys) -> None:  # type: ignore[no-untyped-def]
    """--connect: the script starts no fleet; the scenario only gives the polygon."""
    async with SimFleet(load_scenario(scenario_path("tiny")), speedup=25, base_port=0,
                        seed=5) as fleet:
        urls = [a for u in fleet.urls for a in ("--connect", u)]
        rc, out, err = await _run(script, capsys, "survey", *urls)
        reached = {s: fleet.vehicle(s).reached_log for s in fleet.sysids}
    assert rc == 0, err
    done = _completed(out, "survey")
    assert sorted(done) == [1, 2], out
    for s, (item, total) in done.items():  # the vehicles agree: they reached the last item
        assert reached[s] and reached[s][-1] == total - 1 == item - 1, (s, reached[s])
    assert "landmark error vs truth" not in out  # no ground truth over real links


async def test_unknown_scenario_key_exits_2_naming_it(script, capsys, tmp_path: Path  # type: ignore[no-untyped-def]
                                                      ) -> None:
    bad = json.loads(scenario_path("tiny").read_text())
    bad["vehicles"][1]["camera_tilt_deg"] = 10
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    rc = await script("survey").main(["--scenario", str(path), "--base-port", "0"])
    _, err = capsys.readouterr()
    assert rc == 2
    assert "vehicles[1].camera_tilt_deg: unknown key" in err, err


async def test_plan_breaking_a_rule_exits_2_before_upload(script, capsys) -> None:  # type: ignore[no-untyped-def]
    rc, out, err = await _run(script, capsys, "survey", "--speedup", "25",
                              "--set", "fly.max_alt_m=10")
    assert rc == 2
    assert "mission rule violation" in err and "altitude" in err, err
    assert "got to item" not in out


def test_before_any_trust_is_established_only_the_best_tested_may_chase(script, capsys) -> None:  # type: ignore[no-untyped-def]
    """Left a choice among untested drones the planner takes the nearest, and in 10 of 20
    default-scenario runs that was the confidently wrong camera, chasing its own sightings.
    Only the first of the fallback's ranking may chase; once any drone is established,
    every established one may."""
    import argparse

    from droneswarm.geo import GeoOrigin
    from droneswarm.missions.chaser import ChaserTrustConfig
    from droneswarm.missions.own_frame import FrameRule
    from droneswarm.world import DroneEstimate, WorldModel
    from droneswarm.world.build import DroneFrame, WorldBuild

    m = script("intercept")

    def drone(sysid: int, shared: int, log10_p: float) -> DroneEstimate:
        return DroneEstimate(sysid=sysid, time_us=0, position_m=np.zeros(3), yaw_rad=0.0,
                             world_from_local=np.eye(4), frame_known=True, battery_pct=90.0,
                             mode="AUTO", armed=True, link_ok=True,
                             trust_log10_p=(log10_p, 0.0, 0.0, 0.0), consistency_dof=3 * shared)

    def build(shared: int) -> WorldBuild:
        drones = {1: drone(1, shared, -0.1), 2: drone(2, shared, -1.0), 3: drone(3, shared, -0.5)}
        world = WorldModel(version=1, time_us=0, origin=GeoOrigin(47.0, 8.0), drones=drones)
        frames = {s: DroneFrame(np.eye(4), np.eye(3) * 0.03**2) for s in drones}  # GPS-like
        return WorldBuild(world=world, world_from_local={}, merge=None, frames=frames,
                          accepted={s: 40 for s in drones}, rejected={s: 0 for s in drones})

    args = argparse.Namespace(chaser_min_accepted=ChaserTrustConfig.min_accepted,
                              intercept_radius_m=FrameRule.radius_m,
                              frame_k_sigma=FrameRule.k_sigma, frame_share=FrameRule.frame_share)
    untested = build(shared=3)  # below min_shared_tags: nobody's consistency test ran
    cands = dict(untested.world.drones)
    assert m.chasers(args, untested, cands) == (1,)  # the best standing only
    assert "only the best tested may chase" in capsys.readouterr().out
    assert m.chasers(args, untested, {s: cands[s] for s in (2, 3)}) == (3,)
    tested = build(shared=8)  # every one established (p-values above the 1e-2 bar)
    assert m.chasers(args, tested, dict(tested.world.drones)) == (1, 2, 3)


async def test_a_survey_that_found_no_target_says_what_each_drone_saw_and_how_it_ended(
        script) -> None:  # type: ignore[no-untyped-def]
    """The exit-2 message of an intercept whose survey found nothing names, per drone, its
    target sightings and how its survey flight ended (it said only "no target seen")."""
    from droneswarm.swarm.swarm import DroneOutcome
    mod = script("intercept")
    target = types.SimpleNamespace(kind="target")
    tag = types.SimpleNamespace(kind="tag")
    inputs = {1: types.SimpleNamespace(observations=[target, tag, target]),
              2: types.SimpleNamespace(observations=[tag])}
    swarm = types.SimpleNamespace(sup=types.SimpleNamespace(inputs=lambda: inputs))

    async def done(r: DroneOutcome) -> DroneOutcome:
        return r

    async def fails() -> DroneOutcome:
        raise RuntimeError("link gone")

    flights = {1: asyncio.create_task(done(DroneOutcome(1, True, 6, 7))),
               2: asyncio.create_task(done(DroneOutcome(2, False, 2, 7, "lost its link"))),
               3: asyncio.create_task(fails())}
    await asyncio.gather(*flights.values(), return_exceptions=True)
    text = mod.survey_report(swarm, flights)
    assert "drone 1: 2, drone 2: 0" in text
    assert "drone 1: got to item 7/7 and landed (completed)" in text
    assert "drone 2: got to item 3/7 and landed (INCOMPLETE: lost its link)" in text
    assert "drone 3: failed: link gone" in text


async def test_an_intercept_waits_for_a_chaser_while_the_survey_flies(  # type: ignore[no-untyped-def]
        script, capsys, monkeypatch) -> None:
    """A track seen before any drone may chase (no trust established, GPS-denied frames
    too loose) ended the run with exit 2 seconds before a drone qualified (1 in 8 runs
    of seed 1). While the survey flies, the script now takes the first later build with
    a chaser; after the survey, the latest, for chase() to refuse by name."""
    mod = script("intercept")
    builds = [types.SimpleNamespace(name=f"b{i}", world=types.SimpleNamespace(drones={}))
              for i in range(4)]
    may = {"b2"}  # the builds in which some drone may chase
    monkeypatch.setattr(mod, "chasers", lambda args, b, c, say=print:
                        (1,) if b.name in may else ())
    monkeypatch.setattr(mod, "tracked", lambda world, now_us, args: True)
    monkeypatch.setattr(mod, "vehicle_time_us", lambda swarm: 0)

    class Sup:
        latest = builds[0]

        async def world(self):  # type: ignore[no-untyped-def]
            for b in builds[1:3]:
                self.latest = b
                yield b.world

        async def build_now(self):  # type: ignore[no-untyped-def]
            return builds[3]

    survey_done = asyncio.Event()
    flights = {1: asyncio.create_task(survey_done.wait())}
    swarm = types.SimpleNamespace(sup=Sup())
    got = await mod.wait_for_chaser(None, swarm, builds[0], flights)
    assert got is builds[2]
    assert "surveying on until one may" in capsys.readouterr().out
    may.clear()  # nobody ever may: once the survey is over, the latest build
    survey_done.set()
    await flights[1]
    swarm = types.SimpleNamespace(sup=Sup())
    assert await mod.wait_for_chaser(None, swarm, builds[0], flights) is builds[3]
    may.add("b0")  # the first build has a chaser: taken as it is
    assert await mod.wait_for_chaser(None, swarm, builds[0], flights) is builds[0]
