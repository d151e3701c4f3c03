"""The summary text: fits 100 columns, no cell wraps, full evidence in numbered notes."""

from __future__ import annotations

import re

import report_data as rd
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.report.summary import DroneRow, FlightSummary, PhaseRow, RunInfo
from droneswarm.report.tables import DRONES, summary_text

RUN = RunInfo(
    (PhaseRow("survey", (1, 2, 3, 4), 13.3, {1: "31 items", 2: "FAILED: no answer in 5 s"}),),
    ("revisit: drones [2] not used (faulty, link lost or frame unknown) " * 3,),
    True, {1: "rtl", 2: "rtl (no answer)"})


def _section_rows(text: str, heading: str) -> list[str]:
    """The body rows of the table printed under `heading` (after its ─── rule)."""
    lines = text.splitlines()
    i = lines.index(heading)
    assert set(lines[i + 2]) == {"─"}, lines[i + 2]
    rows = []
    for line in lines[i + 3:]:
        if not line or line.startswith("  ["):
            break
        rows.append(line)
    return rows


def test_every_line_fits_100_columns_with_long_evidence() -> None:
    for s in (rd.summary(), rd.summary(fused_wins=False), rd.summary(has_truth=False)):
        text = summary_text(s, RUN)
        too_long = [line for line in text.splitlines() if len(line) > 100]
        assert not too_long, too_long


def test_the_drones_table_has_one_line_per_drone_and_short_evidence() -> None:
    text = summary_text(rd.summary(), RUN)
    rows = _section_rows(text, DRONES)
    assert [r.split()[0] for r in rows] == ["1", "2", "3", "4"]
    assert rows[1].endswith("YES 126/147 rejected [1]")
    assert "…" not in text  # nothing was cut off either


def test_the_full_evidence_is_a_numbered_note_under_the_table() -> None:
    text = summary_text(rd.summary(), RUN)
    note = text[text.index("  [1] drone 2: "):]
    flat = " ".join(note.split())
    assert " ".join(rd.LONG_EVIDENCE.split()) in flat


def test_no_truth_hides_the_error_columns_and_says_why_no_verdict() -> None:
    text = summary_text(rd.summary(has_truth=False))
    assert "error cm" not in text and "ATE" not in text.split(DRONES)[1].splitlines()[0]
    assert "fused map beats every honest drone's own: n/a (no ground truth)" in text


def test_non_finite_numbers_show_as_a_dash() -> None:
    text = summary_text(rd.summary())
    assert "nan" not in text.lower().replace("explanation", "")


def test_the_run_lines_name_phases_warnings_and_the_interruption() -> None:
    text = summary_text(rd.summary(), RUN)
    assert "phase survey: drones [1, 2, 3, 4] in 13.3 s; drone 2 upload FAILED" in text
    assert "warning: revisit: drones [2] not used" in text
    assert "INTERRUPTED: drone 1: rtl, drone 2: rtl (no answer)" in text
    assert "INTERRUPTED" not in summary_text(rd.summary(), RunInfo())


@settings(max_examples=60, derandomize=True, deadline=None)
@given(
    n=st.integers(1, 16),
    evidence=st.text(st.characters(codec="ascii", exclude_categories=("Cc",)), max_size=600),
    rejected=st.integers(0, 10**7),
    ate=st.floats(allow_nan=True, allow_infinity=True, width=32),
)
def test_property_any_fleet_fits_and_never_wraps_a_cell(n: int, evidence: str, rejected: int,
                                                        ate: float) -> None:
    base = rd.summary()
    drones = tuple(DroneRow(s, ate, ate, 10**6, rejected, s % 3 == 0, evidence, True,
                            ("gps", "merged", "unaligned")[s % 3], s % 2 == 0)
                   for s in range(1, n + 1))
    s = FlightSummary(base.landmarks, drones, base.target_errors_m, 10**9, 10**10, base.solo)
    text = summary_text(s, RUN)
    assert max(len(line) for line in text.splitlines()) <= 100
    rows = _section_rows(text, DRONES)
    assert [int(r.split()[0]) for r in rows] == list(range(1, n + 1))
    assert len(re.findall(r"^ {2}\[\d+\] drone ", text, re.M)) == sum(
        1 for d in drones if d.faulty and d.evidence)
