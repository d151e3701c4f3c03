"""summary.json: strict JSON (no NaN), everything a script needs, and summary.txt beside it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import report_data as rd
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.report.jsondoc import dumps, plain, summary_json, write_summary_files
from droneswarm.report.summary import (
    DroneRow,
    FlightSummary,
    OutcomeRow,
    PhaseRow,
    RunInfo,
    SoloRow,
)
from droneswarm.report.tables import summary_text

RUN = RunInfo((PhaseRow("survey", (1, 3), 12.5, {1: "31 items"},
                        {2: OutcomeRow(False, False, 3, 9, "link lost")}),),
              ("drone 2 dropped",), True, {1: "rtl", 3: "hold"})


def _strict(text: str) -> object:
    def refuse(name: str) -> object:
        raise AssertionError(f"non-JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


def test_round_trips_with_no_nan_and_every_section(tmp_path: Path) -> None:
    s = rd.summary(fused_wins=False)  # has NaN errors in it
    txt, js = write_summary_files(tmp_path, s, RUN, extra={"seed": np.int64(3),
                                                           "odd": float("nan")})
    doc = _strict(js.read_text())
    assert isinstance(doc, dict)
    assert _strict(dumps(doc)) == doc  # a fixed point: nothing lost in the round trip
    assert {k: v for k, v in doc.items() if k not in ("seed", "odd")} == _strict(
        dumps(summary_json(s, RUN)))
    for key in ("landmarks", "drones", "trust", "targets", "bytes", "solo_vs_fused",
                "phases", "warnings", "interrupted", "on_exit", "verdict",
                "fused_beats_every_drone", "quarantined"):
        assert key in doc, key
    assert doc["format"] == "droneswarm.summary" and doc["version"] == 1
    assert doc["interrupted"] is True and doc["on_exit"] == {"1": "rtl", "3": "hold"}
    assert doc["quarantined"] == [2]
    assert doc["trust"]["2"]["evidence"] == rd.LONG_EVIDENCE
    assert doc["drones"][1]["evidence_short"] == "YES 126/147 rejected"
    assert doc["drones"][1]["ate_after_m"] is None  # was NaN
    assert doc["landmarks"][3]["error_m"] is None  # was NaN
    assert doc["bytes"] == {"shared": 234_990, "raw": 1_033_761,
                            "raw_over_shared": 1_033_761 / 234_990}
    assert doc["verdict"]["beats"] is False
    assert doc["verdict"]["shortfalls"][0]["sysid"] == 4
    assert doc["verdict"]["shortfalls"][0]["worse_tags"] == [2, 7]
    assert doc["phases"] == [{"name": "survey", "drones": [1, 3], "wall_s": 12.5,
                              "uploads": {"1": "31 items"}, "outcomes": {"2": {
                                  "completed": False, "finished": False, "last_item": 3,
                                  "total": 9, "reason": "link lost"}}}]
    assert doc["seed"] == 3 and doc["odd"] is None
    assert txt.read_text() == summary_text(s, RUN)


def test_extra_keys_never_replace_the_summary(tmp_path: Path) -> None:
    _, js = write_summary_files(tmp_path, rd.summary(), RUN, extra={"interrupted": "no"})
    assert _strict(js.read_text())["interrupted"] is True  # type: ignore[index]


def test_dumps_refuses_a_nan_that_slipped_through() -> None:
    with pytest.raises(ValueError):
        dumps({"x": float("nan")})


def test_plain_turns_numpy_and_containers_into_json_data() -> None:
    out = plain({1: np.array([1.0, np.inf]), "s": {3, 1}, "t": (np.float32(0.5),)})
    assert out == {"1": [1.0, None], "s": [1, 3], "t": [0.5]}


@settings(max_examples=80, derandomize=True, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=4, max_size=4))
def test_property_any_float_gives_strict_json(v: list[float]) -> None:
    base = rd.summary()
    drones = (DroneRow(1, v[0], v[1], 1, 0, False, "", True, "gps"),)
    solo = (SoloRow(1, 1, v[2], v[3]),)
    s = FlightSummary(base.landmarks, drones, {1: v[0]}, 0, 0, solo)
    doc = _strict(dumps(summary_json(s)))
    assert isinstance(doc, dict)
    d = doc["drones"][0]
    for got, want in ((d["ate_before_m"], v[0]), (d["ate_after_m"], v[1])):
        assert got == (want if math.isfinite(want) else None)
