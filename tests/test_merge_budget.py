"""The background merge's budget: the interval and the duty cycle, as a rule and in a flight.

The rule (droneswarm.swarm.merge_budget) is checked under hypothesis against its
definition; the flight checks that the supervisor applies it: in the versions a flight
recorded, every merge starts no sooner than the last one's span / duty after the last
start, so a merge that runs for s seconds leaves the merge process idle for
s (1 / duty - 1) seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.errors import ConfigError
from droneswarm.jobs.fly import FlightJob, FlyRequest
from droneswarm.logs import FlightLog
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.merge_budget import MergeBudget
from droneswarm.swarm.swarm import FleetSpec
from droneswarm.world.versions import TOPIC_WORLD_VERSION, VersionRecord
from sitl.scenario import scenario_path

spans = st.one_of(st.none(), st.integers(0, 10**9))
duties = st.floats(0.01, 1.0)
intervals = st.floats(0.001, 100.0)


@settings(max_examples=300, derandomize=True)
@given(interval_s=intervals, duty=duties, span_us=spans,
       start_us=st.one_of(st.none(), st.integers(0, 10**12)), wait_us=st.integers(0, 10**10))
def test_a_merge_is_due_once_the_interval_and_the_stretched_span_have_passed(
        interval_s: float, duty: float, span_us: int | None, start_us: int | None,
        wait_us: int) -> None:
    b = MergeBudget(interval_s, duty)
    gap = b.gap_us(span_us)
    assert gap >= round(interval_s * 1e6)
    if span_us is not None:
        assert gap >= span_us / duty - 1e-6 * gap  # the span stretched by the duty cycle
        assert gap <= max(round(interval_s * 1e6), math.ceil(span_us / duty) + 1)
    if start_us is None:
        assert b.due(wait_us, None, span_us)  # nothing started yet: a merge is due
        return
    assert b.due(start_us + wait_us, start_us, span_us) == (wait_us >= gap)


@settings(max_examples=100, derandomize=True)
@given(interval_s=intervals, span_us=st.integers(0, 10**9), d1=duties, d2=duties)
def test_a_smaller_duty_never_starts_merges_sooner(interval_s: float, span_us: int,
                                                   d1: float, d2: float) -> None:
    lo, hi = sorted((d1, d2))
    assert MergeBudget(interval_s, lo).gap_us(span_us) >= MergeBudget(interval_s, hi).gap_us(
        span_us)
    # duty 1 is the rule before the budget: back to back, but not sooner than the interval
    assert MergeBudget(interval_s, 1.0).gap_us(span_us) == max(round(interval_s * 1e6),
                                                               span_us)


@pytest.mark.parametrize(("interval_s", "duty", "what"), [
    (2.0, 0.0, "duty"), (2.0, -0.5, "duty"), (2.0, 1.5, "duty"), (2.0, math.nan, "duty"),
    (0.0, 0.5, "interval"), (math.nan, 0.5, "interval"), (-1.0, 0.5, "interval")])
def test_a_budget_out_of_range_is_refused_by_name(interval_s: float, duty: float,
                                                  what: str) -> None:
    with pytest.raises(ConfigError, match=what):
        MergeBudget(interval_s, duty)


def test_a_negative_span_is_refused() -> None:
    with pytest.raises(ConfigError, match="negative"):
        MergeBudget(1.0, 0.5).gap_us(-1)


@pytest.mark.parametrize("bad", ["0", "1.5", "-0.1", "nan"])
def test_the_supervisor_setting_is_checked(bad: str) -> None:
    with pytest.raises(ConfigError, match="merge_duty"):
        SwarmSettings().override([f"supervisor.merge_duty={bad}"])


@pytest.mark.timeout(120)
async def test_a_flight_starts_each_merge_only_after_the_last_ones_span_over_the_duty(
        tmp_path: Path) -> None:
    duty, interval_s = 0.25, 0.2
    settings_ = SwarmSettings().override([
        "sim.base_port=0", "sim.speedup=10", f"supervisor.merge_duty={duty}",
        f"supervisor.merge_interval_s={interval_s}"])
    req = FlyRequest(FleetSpec(sim=2, scenario=scenario_path("tiny")), settings=settings_,
                     logs_root=tmp_path / "logs", name="budget")
    r = await FlightJob(req).run()
    with FlightLog(r.log_path) as log:
        recs = [VersionRecord.from_json(m.decoded)
                for m in log.messages([TOPIC_WORLD_VERSION])]
    starts = [v for v in recs if v.start_merge]
    assert len(starts) >= 3, f"only {len(starts)} merges started in the flight"
    # walk the versions: a start or an on-demand (sync) merge sets the last start; an
    # adoption measures the span of the merge it adopts (its start cut to this cut)
    started_at: dict[int, int] = {}
    last_start_us: int | None = None
    span_us: int | None = None
    checked = 0
    advanced: set[int] = set()
    for v in recs:
        if v.advance is not None:
            advanced.add(v.advance)
        if v.adopt is not None and not v.sync:
            # supervisor.merge_advance: the merge thread folded it up to an earlier version
            assert v.adopt in advanced, (v, "adopted without an advance")
            span_us = v.cut_us - started_at[v.adopt]
        if v.start_merge and last_start_us is not None:
            gap_us = v.cut_us - last_start_us
            assert gap_us >= interval_s * 1e6, (v, gap_us)
            if span_us is not None:
                assert gap_us >= span_us / duty - 1, (v, gap_us, span_us)
                checked += span_us / duty > interval_s * 1e6  # the duty cycle decided
        if v.start_merge or v.sync:
            started_at[v.version] = last_start_us = v.cut_us
    assert checked >= 1, "no merge span was long enough to test the duty cycle"
