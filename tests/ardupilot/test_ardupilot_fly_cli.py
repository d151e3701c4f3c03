"""`droneswarm fly --connect ... --field FILE` end to end against ArduCopter SITL, as a
user runs it: readiness progress lines, homes from HOME_POSITION, a geofence derived
from the field (refused, naming the home, when a home is outside), the survey flown on
every vehicle, the run folder (log, plans, map, summary), the log replayed, and the
missions/ survey script flown against the same vehicles."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ardupilot_sitl import ROOT, ArduPilotSitl

from droneswarm.geo import GeoOrigin


def write_geojson(path: Path, origin: GeoOrigin, ne_m: list[list[float]]) -> Path:
    ring = []
    for n, e in ne_m:
        lat, lon, _ = origin.to_geodetic(np.array([n, e, 0.0]))
        ring.append([lon, lat])
    doc = {"type": "Feature", "properties": {"name": "field"},
           "geometry": {"type": "Polygon", "coordinates": [ring + ring[:1]]}}  # fmt: skip
    path.write_text(json.dumps(doc))
    return path


def write_plan_fence(path: Path, origin: GeoOrigin, ne_m: list[list[float]]) -> Path:
    """A QGroundControl .plan whose inclusion geofence is the field."""
    poly = [list(origin.to_geodetic(np.array([n, e, 0.0]))[:2]) for n, e in ne_m]
    doc = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
           "mission": {"version": 2, "firmwareType": 3, "items": [],
                       "plannedHomePosition": [origin.lat_deg, origin.lon_deg, origin.alt_m]},
           "geoFence": {"version": 2, "circles": [],
                        "polygons": [{"inclusion": True, "polygon": poly, "version": 1}]},
           "rallyPoints": {"version": 2, "points": []}}  # fmt: skip
    path.write_text(json.dumps(doc))
    return path


def cli(*args: str, cwd: Path, timeout_s: float = 150.0) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True,
        timeout=timeout_s,
    )  # fmt: skip


def run_folder(logs: Path) -> Path:
    runs = [p for p in logs.iterdir() if p.is_dir() and p.name != "latest"]
    assert len(runs) == 1, runs
    return runs[0]


def check_run(run: Path, sysids: list[int]) -> dict:  # type: ignore[type-arg]
    """The run folder holds the log, plans, map and summary; the survey was flown to its
    last item by every drone."""
    assert (run / "flight.mcap").stat().st_size > 10_000
    assert (run / "map.png").stat().st_size > 1000
    assert (run / "summary.txt").exists() and (run / "config.json").exists()
    summary = json.loads((run / "summary.json").read_text())
    survey = summary["phases"][0]
    assert survey["name"] == "survey" and survey["drones"] == sysids
    for s in sysids:
        out = survey["outcomes"][str(s)]
        assert out["completed"] and out["finished"], out
        plan = json.loads((run / "missions" / "survey" / f"drone_{s}.plan").read_text())
        assert plan["mission"]["firmwareType"] == 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
        rows = (run / "missions" / "survey" / f"drone_{s}.waypoints").read_text().splitlines()
        assert rows[0] == "QGC WPL 110" and rows[1].split("\t")[:4] == ["0", "1", "0", "16"]
    return summary


# longer than the 60 s default: two SITL boots' worth of EKF time, a survey flown twice
# (the fly job, then missions/survey.py) and a replay, on a 2-core machine
@pytest.mark.timeout(240)
def test_fly_two_arducopters_then_replay_then_mission_script(ardupilot_sitl, tmp_path) -> None:  # type: ignore[no-untyped-def]
    sitl: ArduPilotSitl = ardupilot_sitl(2, spacing_m=10.0)
    origin = GeoOrigin(*sitl.home)
    field = write_geojson(tmp_path / "field.geojson", origin,
                          [[10.0, -10.0], [40.0, -10.0], [40.0, 25.0], [10.0, 25.0]])  # fmt: skip
    connect = [a for v in sitl.vehicles for a in ("--connect", v.url)]
    logs = tmp_path / "logs"
    res = cli("-m", "droneswarm.cli", "fly", *connect, "--field", str(field),
              "--logs", str(logs), cwd=tmp_path)  # fmt: skip
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "sysid 1: ready after" in res.stdout and "sysid 2: ready after" in res.stdout
    run = run_folder(logs)
    check_run(run, [1, 2])

    rep = cli("-m", "droneswarm.cli", "replay", str(run / "flight.mcap"),
              "--logs", str(tmp_path / "replays"), cwd=tmp_path)  # fmt: skip
    assert rep.returncode == 0, rep.stdout[-3000:] + rep.stderr[-3000:]

    script = cli(str(ROOT / "missions" / "survey.py"), *connect, "--field", str(field),
                 "--timeout", "60", cwd=tmp_path)  # fmt: skip
    assert script.returncode == 0, script.stdout[-3000:] + script.stderr[-3000:]
    assert "survey: drone 1:" in script.stdout and "survey: drone 2:" in script.stdout
    assert sitl.alive() == [True, True]


# longer than the 60 s default: three SITL instances get ready and fly on 2 cores
@pytest.mark.timeout(240)
def test_three_arducopters_elsewhere_field_from_plan_and_refusal(ardupilot_sitl, tmp_path) -> None:  # type: ignore[no-untyped-def]
    home = (-35.3600, 149.1700, 600.0)  # not the default CMAC field
    sitl: ArduPilotSitl = ardupilot_sitl(3, home=home, spacing_m=30.0)
    origin = GeoOrigin(*home)
    connect = [a for v in sitl.vehicles for a in ("--connect", v.url)]
    # a field 200 m north: drones' homes are far outside field + margin -> refused
    far = write_plan_fence(tmp_path / "far.plan", origin,
                           [[200.0, 0.0], [240.0, 0.0], [240.0, 60.0], [200.0, 60.0]])  # fmt: skip
    logs = tmp_path / "logs"
    res = cli("-m", "droneswarm.cli", "fly", *connect, "--field", str(far), "--logs", str(logs),
              "--no-revisit", cwd=tmp_path)  # fmt: skip
    assert res.returncode == 2, res.stdout[-2000:] + res.stderr[-2000:]
    for s in (1, 2, 3):
        assert f"drone {s} home is" in res.stderr
    assert not logs.exists() or run_folders_none(logs)  # nothing flew: nothing left behind

    near = write_plan_fence(tmp_path / "near.plan", origin,
                            [[10.0, -5.0], [40.0, -5.0], [40.0, 65.0], [10.0, 65.0]])  # fmt: skip
    res = cli("-m", "droneswarm.cli", "fly", *connect, "--field", str(near), "--logs", str(logs),
              "--no-revisit", cwd=tmp_path)  # fmt: skip
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    check_run(run_folder(logs), [1, 2, 3])
    assert sitl.alive() == [True, True, True]


def run_folders_none(logs: Path) -> bool:
    return not [p for p in logs.iterdir() if p.is_dir() and p.name != "latest"]
