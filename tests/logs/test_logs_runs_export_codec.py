"""Run folders, TUM / CSV export, and the exact JSON codec of world models."""

from __future__ import annotations

import csv
import math
import os
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from logs_fixtures import T0_US, sample_world

from droneswarm.logs import FlightLog, LogError, export_landmarks_csv, export_tum, new_run_dir
from droneswarm.logs.exactjson import a2j, dumps, j2a
from droneswarm.logs.worldcodec import world_from_json, world_to_json

NOW = datetime(2026, 12, 13, 19, 0, 5, tzinfo=UTC)


def test_new_run_dir_never_reuses_and_points_latest(tmp_path: Path) -> None:
    a = new_run_dir(tmp_path, "demo", now=NOW)
    (a / "flight.mcap").write_bytes(b"x")
    b = new_run_dir(tmp_path, "demo", now=NOW)
    c = new_run_dir(tmp_path, "demo", now=NOW)
    assert a.name == "20261213T190005Z-demo"
    assert b.name == "20261213T190005Z-demo-2" and c.name == "20261213T190005Z-demo-3"
    assert (a / "flight.mcap").read_bytes() == b"x"
    latest = tmp_path / "latest"
    assert latest.is_symlink() and os.readlink(latest) == c.name
    assert latest.resolve() == c.resolve()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    for bad in ("", "../x", "a/b", "latest", " x"):
        with pytest.raises(LogError, match="run name"):
            new_run_dir(tmp_path, bad)
    assert new_run_dir(tmp_path / "new" / "root").parent == tmp_path / "new" / "root"


def test_export_tum_and_landmarks(full_log: Path, tmp_path: Path) -> None:
    with FlightLog(full_log) as log:
        rep = export_tum(log, tmp_path / "out")
        lrep = export_landmarks_csv(log, tmp_path / "out" / "landmarks.csv")
    lines = (tmp_path / "out" / "drone1.tum").read_text().splitlines()
    assert lines[0].startswith("#") and "drone1_local" in lines[0]
    rows = [ln.split() for ln in lines[1:]]
    assert len(rows) == 3 == rep.rows["drone1"]
    sec = (T0_US + 500_000) // 1_000_000
    assert rows[1][0] == f"{sec}.500000000"
    vals = [float(v) for v in rows[1][1:]]
    assert vals[:3] == [1.0, 0.5, -30.0]
    assert vals[5:] == pytest.approx([math.sin(0.05), math.cos(0.05)])
    with open(tmp_path / "out" / "landmarks.csv") as f:
        table = list(csv.DictReader(f))
    assert [r["tag_id"] for r in table] == ["1", "2", "3"] and lrep.rows["landmarks"] == 3
    w = sample_world(3, T0_US + 1_000_000)
    assert float(table[1]["x_m"]) == w.landmarks[2].position_m[0]
    assert float(table[2]["cov_yy"]) == w.landmarks[3].cov_m2[1, 1]
    assert table[2]["conflict"] == "1" and "landmarks: 3 rows" in str(lrep)


floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(st.lists(floats, min_size=9, max_size=9))
def test_exact_arrays_round_trip_bit_for_bit(xs: list[float]) -> None:
    a = np.array(xs).reshape(3, 3)
    b = j2a(__import__("json").loads(dumps({"a": a2j(a)}))["a"])
    assert b.shape == (3, 3)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    assert same.all() and (np.signbit(a) == np.signbit(b))[~np.isnan(a)].all()


def test_world_round_trip_is_exact() -> None:
    w = sample_world(5)
    w2 = world_from_json(__import__("json").loads(dumps(world_to_json(w))))
    assert world_to_json(w2) == world_to_json(w)
    assert w2.drones[1].world_from_local.tobytes() == w.drones[1].world_from_local.tobytes()
    assert w2.targets[7].cov.tobytes() == w.targets[7].cov.tobytes()
    assert w2.faulty_drones == [2] and w2.notes == ("test",)


def test_frame_reason_survives_the_codec_and_old_logs_read_empty() -> None:
    import json
    from dataclasses import replace

    w = sample_world(5)
    why = "drone 2: 1 tag shared with the aligned drones (need 2 mutually consistent)"
    drones = dict(w.drones)
    drones[2] = replace(drones[2], frame_reason=why)
    w = replace(w, drones=drones)
    doc = json.loads(dumps(world_to_json(w)))
    back = world_from_json(doc)
    assert back.drones[2].frame_reason == why
    assert back.drones[1].frame_reason == ""
    assert world_to_json(back) == world_to_json(w)
    # a world model logged before frame_reason was carried: read, the reason empty
    for d in doc["drones"]:
        del d["frame_reason"]
    old = world_from_json(doc)
    assert [d.frame_reason for d in old.drones.values()] == ["", ""]
    assert old.drones[2].trust_evidence == w.drones[2].trust_evidence


def test_every_drone_field_survives_the_codec() -> None:
    """Each DroneEstimate field set to a value unlike its default comes back equal: a field
    the codec forgets (consistency_dof was, and a replayed world then refused every chaser,
    droneswarm.missions.chaser) fails here, not in a replay."""
    import json
    from dataclasses import fields, replace

    from droneswarm.world.model import DroneEstimate

    w = sample_world(5)
    d = w.drones[2]
    odd: dict[str, object] = {
        "faulty": True, "fault_evidence": "x", "security": (("bad signature", 3),),
        "trust_log10_p": (-1.0, -2.0, -3.0, -4.0), "equivocated": 5, "minority_keys": 6,
        "trust_evidence": "y", "consistency_dof": 27, "frame_reason": "z",
        "battery_pct": 41.0, "mode": "AUTO", "armed": True, "link_ok": False,
        "frame_known": False, "yaw_rad": 0.25, "time_us": d.time_us + 1, "sysid": 2,
        "position_m": np.array([1.0, 2.0, 3.0]), "world_from_local": np.eye(4) * 2.0,
    }
    names = {f.name for f in fields(DroneEstimate)}
    assert names == set(odd), f"add the new DroneEstimate fields here: {names ^ set(odd)}"
    d = replace(d, **odd)  # type: ignore[arg-type]
    w = replace(w, drones={**w.drones, 2: d})
    back = world_from_json(json.loads(dumps(world_to_json(w)))).drones[2]
    for name in sorted(names):
        a, b = getattr(d, name), getattr(back, name)
        same = np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
        assert same, (name, a, b)
