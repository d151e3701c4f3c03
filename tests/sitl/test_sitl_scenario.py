"""Scenario files load, the default one holds what the demo needs, bad ones are named."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

from droneswarm.errors import ConfigError
from sitl.cli import main as sitl_main
from sitl.scenario import (
    ScenarioError,
    default_scenario_path,
    load_scenario,
    scenario_path,
)


def _default_dict() -> dict[str, Any]:
    return json.loads(default_scenario_path().read_text())


def test_default_scenario_has_the_demo_ingredients() -> None:
    s = load_scenario(default_scenario_path())
    assert [v.sysid for v in s.vehicles] == [1, 2, 3, 4]
    assert 10 <= len(s.tags) <= 14
    xs = [t.position_ned_m[0] for t in s.tags]
    ys = [t.position_ned_m[1] for t in s.tags]
    assert max(xs) - min(xs) > 60 and max(ys) - min(ys) > 60  # spread over the field
    assert len(s.targets) == 1
    v1, v2, v3, v4 = s.vehicles
    assert v1.gps.enabled and v1.camera.reported_std_m is None
    liar_bias = math.hypot(*v2.camera.bias_m)
    assert v2.gps.enabled and 2.5 <= liar_bias <= 4.0
    assert v2.camera.reported_std_m is not None and max(v2.camera.reported_std_m) <= 0.1
    for v, yaw in ((v3, 25.0), (v4, -40.0)):
        assert not v.gps.enabled
        assert v.local_frame.yaw_offset_deg == yaw
        assert v.odometry.drift_m_per_sqrt_s > 0
    assert all(v.link.loss_pct == 10.0 for v in s.vehicles)
    assert len(s.survey.polygon_ned_m) >= 3
    assert s.origin.geo().lat_deg == pytest.approx(47.397742)


def test_tiny_scenario_is_small_and_fault_free() -> None:
    s = load_scenario(scenario_path("tiny"))
    assert 1 <= len(s.vehicles) <= 2
    assert all(v.link.loss_pct == 0 and v.gps.enabled for v in s.vehicles)


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda d: d["vehicles"][2].update(camera={"bias_m": [1, 2]}),
            "vehicles[2].camera.bias_m: wrong number of items",
        ),
        (lambda d: d["vehicles"][0].update(colour="red"), "vehicles[0].colour: unknown key"),
        (lambda d: d.update(extra=1), "extra: unknown key"),
        (lambda d: d["vehicles"][1].update(sysid=1), "vehicles[1].sysid: duplicate sysid 1"),
        (lambda d: d["vehicles"][3]["link"].update(loss_pct=120), "vehicles[3].link.loss_pct"),
        (lambda d: d["tags"][4].update(id=3), "tags[4].id: duplicate tag id 3"),
        (lambda d: d["tags"][0].update(id=600), "tags[0].id: must be a tag36h11 id"),
        (lambda d: d["origin"].update(lat_deg="north"), "origin.lat_deg: expected a finite number"),
        (
            lambda d: d["vehicles"][0]["gps"].update(enabled=1),
            "vehicles[0].gps.enabled: expected true",
        ),
        (lambda d: d["survey"].update(polygon_ned_m=[[0, 0], [1, 1]]), "survey.polygon_ned_m"),
        (lambda d: d["tags"][0].pop("position_ned_m"), "tags[0].position_ned_m: required"),
        (lambda d: d.update(vehicles=[]), "vehicles: needs at least one vehicle"),
        (lambda d: d["vehicles"][0].update(camera=[]), "vehicles[0].camera: expected an object"),
    ],
)
def test_bad_fields_are_named(mutate: Any, message: str) -> None:
    d = copy.deepcopy(_default_dict())
    mutate(d)
    with pytest.raises(ScenarioError) as err:
        load_scenario(d)
    assert message in str(err.value)
    assert isinstance(err.value, ConfigError)


def test_bad_json_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "x",\n "vehicles": [}')
    with pytest.raises(ScenarioError, match=r"not valid JSON \(line 2"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "nope.json")


def test_cli_exits_2_on_a_bad_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _default_dict()
    d["vehicles"][0]["camera"] = {"bias_m": [1, 2]}
    path = tmp_path / "s.json"
    path.write_text(json.dumps(d))
    assert sitl_main(["--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert "vehicles[0].camera.bias_m: wrong number of items" in err


def test_grid_fleet_scales_the_default_mix() -> None:
    from sitl.generate import grid_fleet

    s = grid_fleet(16)
    assert [v.sysid for v in s.vehicles] == list(range(1, 17))
    starts = {v.start_ned_m for v in s.vehicles}
    assert len(starts) == 16  # nobody starts on another drone
    assert sum(not v.gps.enabled for v in s.vehicles) == 8  # same mix as default.json
    assert s.tags == load_scenario(default_scenario_path()).tags
    clean = grid_fleet(5, faults=False)
    assert all(v.gps.enabled and v.link.loss_pct == 0 for v in clean.vehicles)
    assert all(v.camera.bias_m == (0.0, 0.0, 0.0) for v in clean.vehicles)
    with pytest.raises(ScenarioError, match="n: expected 1..250"):
        grid_fleet(0)
    with pytest.raises(ScenarioError, match="n: expected 1..250"):
        grid_fleet(251)
