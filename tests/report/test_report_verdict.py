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
    assert "tag 2 pulled toward drone 1, whose own estimates are 50 cm off (drone 4's: 30 cm)" \
        in text


def test_a_gps_drone_pulled_by_gps_denied_frames_is_told_shared_frame_errors() -> None:
    # the numbers of a real 4-drone flight whose verdict was no (drone 1: 8.0 vs 8.5 cm)
    lms = tuple(LandmarkRow(t, 0.1, 0.05, 50, 0, 0.1, 1, seen) for t, seen in (
        (0, (1,)), (1, (1, 3, 4)), (5, (1, 3, 4)), (7, (1, 3, 4))))
    drones = (DroneRow(1, 0.03, 0.2, 356, 0, False, "", True, "gps"),
              DroneRow(3, 0.3, 0.5, 400, 0, False, "", True, "merged"),
              DroneRow(4, 0.5, 0.3, 580, 0, False, "", True, "merged"))
    solo = (
        SoloRow(1, 4, 0.080, 0.085, (SoloTag(0, 0.043, 0.040), SoloTag(1, 0.019, 0.021),
                                     SoloTag(5, 0.049, 0.051), SoloTag(7, 0.188, 0.202))),
        SoloRow(3, 3, 0.53, 0.44, (SoloTag(1, 0.05, 0.021), SoloTag(5, 0.3, 0.051),
                                   SoloTag(7, 0.45, 0.202))),
        SoloRow(4, 3, 0.42, 0.29, (SoloTag(1, 0.06, 0.021), SoloTag(5, 0.01, 0.051),
                                   SoloTag(7, 0.4, 0.202))),
    )
    v = verdict(FlightSummary(lms, drones, solo=solo))
    [f] = v.shortfalls
    assert f.sysid == 1 and f.worse_tags == (1, 5, 7)
    [reason] = f.reasons
    assert reason.startswith("shared frame errors: tags 1, 5, 7 also seen through the "
                             "GPS-denied frames of drones 3, 4, whose own estimates are "
                             "5-45 cm off (drone 1's: 2-19 cm)"), reason


def test_a_worse_tag_seen_by_the_drone_alone_is_said_so() -> None:
    lms = (LandmarkRow(5, 0.2, 0.05, 10, 3, 0.1, 1, (1,)),)
    drones = (DroneRow(1, 0.1, 0.1, 10, 0, False, "", True, "gps"),)
    s = FlightSummary(lms, drones, solo=(SoloRow(1, 1, 0.1, 0.2, (SoloTag(5, 0.1, 0.2),)),))
    [f] = verdict(s).shortfalls
    assert f.reasons == ("tag 5 seen by it alone: the fused estimate differs from its own by "
                         "the gate's choice of observations and the frame uncertainty added",)


def test_a_drone_that_saw_its_tags_alone_is_a_tie() -> None:
    lms = (LandmarkRow(5, 0.1, 0.05, 10, 0, 0.1, 1, (1,)),)
    drones = (DroneRow(1, 0.1, 0.1, 10, 0, False, "", True, "gps"),)
    s = FlightSummary(lms, drones, solo=(SoloRow(1, 1, 0.1, 0.1, (SoloTag(5, 0.1, 0.1),)),))
    [f] = verdict(s).shortfalls
    assert f.worse_tags == () and f.reasons[0].startswith("a tie")


def test_no_truth_gives_no_verdict() -> None:
    v = verdict(rd.summary(has_truth=False))
    assert v.beats is None and "n/a" in v.headline


def test_a_tie_is_not_beaten_but_never_worse() -> None:
    """Issue 13's target is "never worse": a drone whose tags only it saw ties exactly."""
    lms = (LandmarkRow(0, 0.04, 0.05, 20, 0, 0.04, 1, (1,)),
           LandmarkRow(1, 0.05, 0.05, 20, 0, 0.05, 1, (1, 3)))
    drones = (DroneRow(1, 0.03, 0.2, 40, 0, False, "", True, "gps"),
              DroneRow(3, 0.3, 0.5, 20, 0, False, "", True, "merged"))
    solo = (SoloRow(1, 1, 0.040, 0.040, (SoloTag(0, 0.040, 0.040),)),
            SoloRow(3, 1, 0.090, 0.050, (SoloTag(1, 0.090, 0.050),)))
    s = FlightSummary(lms, drones, solo=solo)
    v = verdict(s)
    assert v.beats is False and v.never_worse is True
    assert v.headline == "fused map beats every honest drone's own: no (never worse: yes)"
    [f] = v.shortfalls
    assert f.sysid == 1 and f.worse_tags == ()
    worse = FlightSummary(lms, drones, solo=(SoloRow(1, 1, 0.040, 0.041,
                                                     (SoloTag(0, 0.040, 0.041),)),))
    assert verdict(worse).never_worse is False
    assert "(never worse: no)" in verdict(worse).headline
