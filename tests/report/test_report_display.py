"""What `droneswarm fly` prints: the final result, the live table, the progress lines."""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import report_data as rd
from rich.console import Console

from droneswarm.cli.display import LineDisplay, drone_issues, fleet_table, print_result
from droneswarm.jobs.fly import FlightResult
from droneswarm.report.summary import RunInfo
from droneswarm.swarm.swarm import DroneOutcome, PhaseReport, UploadOutcome
from droneswarm.world.build import WorldBuild
from droneswarm.world.model import WorldModel


def _result(tmp_path: Path, interrupted: bool) -> FlightResult:
    run_dir = tmp_path / "20261216T000000Z-fly"
    files = tuple(run_dir / "missions" / "survey" / f"drone_{s}.plan" for s in (1, 2)) + (
        run_dir / "map.png", run_dir / "summary.txt", run_dir / "summary.json")
    build = WorldBuild(rd.world(), {}, None)
    phases = (PhaseReport("survey", (1, 3), 12.0, {1: UploadOutcome(31),
                                                  2: UploadOutcome(error="no answer")},
                          {1: DroneOutcome(1, True, 30, 31)}),)
    return FlightResult(run_dir, run_dir / "flight.mcap", build, rd.summary(), True, phases,
                        files, ("drone 2 dropped out",), interrupted,
                        {1: "rtl", 3: "rtl"} if interrupted else {})


def test_print_result_interrupted_names_the_run_folder_and_what_vehicles_were_told(
        tmp_path: Path) -> None:
    out = io.StringIO()
    print_result(_result(tmp_path, True), 42.0, out)
    text = out.getvalue()
    assert "INTERRUPTED: drone 1: rtl, drone 3: rtl" in text
    doc_phase = RunInfo.of(_result(tmp_path, True).phases).phases[0]
    assert doc_phase.outcomes[1].finished and doc_phase.uploads[2] == "FAILED: no answer"
    assert f"run folder: {tmp_path / '20261216T000000Z-fly'}" in text
    assert "flight log: " in text and "missions/survey/: 2 files (.plan)" in text
    assert "phase survey: drones [1, 3] in 12.0 s; drone 2 upload FAILED: no answer" in text
    assert "warning: drone 2 dropped out" in text
    assert text.splitlines()[-1].endswith("wall time 42.0 s; INTERRUPTED")
    table_part = text[:text.index("run folder:")]
    assert max(len(line) for line in table_part.splitlines()) <= 100


def test_print_result_of_a_whole_flight_says_no_interruption(tmp_path: Path) -> None:
    out = io.StringIO()
    print_result(_result(tmp_path, False), 1.0, out)
    assert "INTERRUPTED" not in out.getvalue()
    assert "run folder: " in out.getvalue()


def test_the_live_table_has_an_issues_column() -> None:
    w = rd.world()  # drone 2 quarantined, drone 3 link lost
    assert drone_issues(w.drones[2]) == ["QUARANTINED"]
    assert drone_issues(w.drones[3]) == ["LINK LOST"]
    assert drone_issues(w.drones[1]) == []
    buf = io.StringIO()
    Console(file=buf, width=100, no_color=True).print(fleet_table(w, {1: 5}))
    text = buf.getvalue()
    rows = {line.split("│")[1].strip(): line for line in text.splitlines()
            if line.count("│") > 5 and line.split("│")[1].strip().isdigit()}
    assert sorted(rows) == ["1", "2", "3", "4"] and "…" not in text, text
    assert "issues" in text and max(map(len, text.splitlines())) <= 100
    assert "QUARANTINED" in rows["2"] and "LINK LOST" in rows["3"]
    assert "QUARANTINED" not in rows["1"] and "LINK LOST" not in rows["1"]
    assert rows["1"].rstrip(" │").endswith("0")  # refused frames, the last column


def test_refused_frames_are_an_issue_in_the_progress_lines() -> None:
    w = _with(rd.world(faulty=None), 1, security=(("bad_signature", 7), ("crc", 3)))
    assert drone_issues(w.drones[1]) == ["7 frames REFUSED"]
    out = io.StringIO()
    LineDisplay(out).update(w, 0.5, "survey")
    assert "drone 1 AUTO 7 frames REFUSED" in out.getvalue()


def _with(w: WorldModel, sysid: int, **kw: object) -> WorldModel:
    drones = dict(w.drones)
    drones[sysid] = dataclasses.replace(drones[sysid], **kw)
    return dataclasses.replace(w, drones=drones)


def test_line_display_prints_changes_at_once_and_progress_at_most_every_period() -> None:
    out = io.StringIO()
    d = LineDisplay(out, every_s=3600.0)  # no second progress line within a phase
    w = rd.world(faulty=None)
    d.update(w, 0.1, "survey", {1: 3})
    d.update(w, 0.2, "survey", {1: 4})  # same phase, too soon: nothing
    w2 = _with(_with(_with(w, 1, mode="RTL"), 4, mode="RTL"), 3, link_ok=True, faulty=True)
    d.update(w2, 0.3, "survey")
    d.update(w2, 0.0, "revisit")  # a new phase: a progress line
    lines = [line.split("] ", 1)[1] for line in out.getvalue().splitlines()]
    assert lines[0].startswith("survey  10% | world v9: 6 tags, 147 obs rejected | "
                               "drone 1 AUTO 3 obs | drone 2 AUTO | drone 3 AUTO LINK LOST")
    assert lines[1:3] == ["drones 1, 4: mode AUTO -> RTL",
                          "drone 3: link back, QUARANTINED"]  # no evidence text: no reason
    assert lines[3].startswith("revisit   0% |") and "drone 3 AUTO QUARANTINED" in lines[3]
    assert len(lines) == 4
    d.status("survey: uploading")
    assert out.getvalue().splitlines()[-1].endswith("] survey: uploading")


def test_line_display_says_why_a_drone_is_quarantined_and_why_it_is_released() -> None:
    """The demo's early transient: an honest drone quarantined while it disagrees with the
    liar, released once re-tested without it. Both lines say why, with the liar named."""
    out = io.StringIO()
    d = LineDisplay(out, every_s=3600.0)
    w = rd.world(faulty=None)
    d.update(w, 0.1, "survey")
    why = ("quarantined: the consistency test is significant (log10 p=-5.2 < -4.0); "
           "12 of 40 rows rejected")
    w2 = _with(w, 1, faulty=True, fault_evidence=why)
    d.update(w2, 0.2, "survey")
    w3 = _with(_with(w2, 2, faulty=True, fault_evidence="quarantined: the rejections test "
                     "is significant (log10 p=-90.0 < -4.0)"), 1, faulty=False,
               fault_evidence="")
    d.update(w3, 0.3, "survey")
    w4 = _with(w3, 2, faulty=False, fault_evidence="")
    d.update(w4, 0.4, "survey")
    lines = [line.split("] ", 1)[1] for line in out.getvalue().splitlines()[1:]]
    assert lines == [
        "drone 1: QUARANTINED (the consistency test is significant)",
        "drone 1: quarantine cleared (its tests pass without drone 2)",
        "drone 2: QUARANTINED (the rejections test is significant)",
        "drone 2: quarantine cleared (its tests pass)",
    ]
