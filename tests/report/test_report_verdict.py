"""The verdict explains itself: which drone, by how much, and the likely reason."""

from __future__ import annotations

import report_data as rd

from droneswarm.report.summary import DroneRow, FlightSummary, LandmarkRow, SoloRow, SoloTag
from droneswarm.report.verdict import verdict


def test_yes_has_no_shortfalls() -> None:
    v = verdict(rd.summary())
    assert v.beats is True and v.shortfalls == ()
    assert v.lines() == ["fused map beats every honest drone's own: yes"]


def test_no_names_the_drone_the_margin_and_the_reasons() -> None:
    v = verdict(rd.summary(fused_wins=False))
    assert v.beats is False
    [f] = v.shortfalls
    assert f.sysid == 4 and f.worse_tags == (2, 7)
    assert abs(f.margin_m - 0.035) < 1e-12 and round(f.margin_pct) == 13
    text = f.sentence()
    assert "drone 4: fused 30.0 cm vs its own 26.5 cm RMS over its 2 tags (+3.5 cm, +13%)" in text
    # tag 7: only the GPS-denied drones 3 and 4 saw it
    assert "shared frame errors: tag 7 seen only through GPS-denied frames (drones 3, 4)" in text
    # tag 2: GPS drone 1 saw it too and its own estimate (50 cm) is worse than drone 4's
    assert "tag 2 pulled toward drone 1, whose own estimate of it is further off" in text


def test_a_drone_that_saw_its_tags_alone_is_a_tie() -> None:
    lms = (LandmarkRow(5, 0.1, 0.05, 10, 0, 0.1, 1, (1,)),)
    drones = (DroneRow(1, 0.1, 0.1, 10, 0, False, "", True, "gps"),)
    s = FlightSummary(lms, drones, solo=(SoloRow(1, 1, 0.1, 0.1, (SoloTag(5, 0.1, 0.1),)),))
    [f] = verdict(s).shortfalls
    assert f.worse_tags == () and f.reasons[0].startswith("a tie")


def test_no_truth_gives_no_verdict() -> None:
    v = verdict(rd.summary(has_truth=False))
    assert v.beats is None and "n/a" in v.headline
