"""The chaser rule: only drones whose trust is established chase; the reason named for
every other one; the not-quarantined fallback when none is; never a quarantined drone."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.missions import PlanningError
from droneswarm.missions.chaser import ChaserTrustConfig, choose_chasers, standing
from droneswarm.world import DroneEstimate


def _drone(sysid: int, *, faulty: bool = False, log10_p: tuple[float, ...] = (0.0,) * 4,
           minority: int = 0, equivocated: int = 0, shared: int = 8) -> DroneEstimate:
    return DroneEstimate(sysid=sysid, time_us=0, position_m=np.zeros(3), yaw_rad=0.0,
                         world_from_local=np.eye(4), frame_known=True, battery_pct=90.0,
                         mode="AUTO", armed=True, link_ok=True, faulty=faulty,
                         trust_log10_p=tuple(log10_p),  # type: ignore[arg-type]
                         minority_keys=minority, equivocated=equivocated,
                         consistency_dof=3 * shared)


def test_an_honest_drone_with_enough_accepted_contributions_is_established() -> None:
    s = standing(_drone(1), accepted=40, rejected=1)
    assert s.established and s.reason == "" and s.worst_log10_p == 0.0


@pytest.mark.parametrize("drone, accepted, rejected, why", [
    (_drone(2, faulty=True), 40, 0, "quarantined"),
    (_drone(2), 9, 0, "only 9 contributions accepted"),
    (_drone(2, shared=4), 40, 0, "only 4 tags shared with the others"),
    (_drone(2), 40, 6, "6 of 46 contributions rejected"),
    (_drone(2, log10_p=(0.0, -2.5, 0.0, 0.0)), 40, 0, "trust test at log10 p=-2.5"),
    (_drone(2, minority=1), 40, 0, "minority of a conflict on 1 keys"),
    (_drone(2, equivocated=2), 40, 0, "2 ids equivocated"),
])
def test_each_rule_it_breaks_is_named(drone: DroneEstimate, accepted: int, rejected: int,
                                      why: str) -> None:
    s = standing(drone, accepted, rejected)
    assert not s.established and why in s.reason


def test_a_liar_not_yet_quarantined_is_not_chosen_even_when_it_is_the_only_airborne() -> None:
    # the default scenario's drone 2 before its quarantine: few of its tags accepted
    # (most fail the gate against the others'), a consistency test already at 1e-3
    drones = {1: _drone(1), 2: _drone(2, log10_p=(-1.0, -3.0, 0.0, 0.0)), 3: _drone(3)}
    choice = choose_chasers(drones, [1, 2, 3], {1: 30, 2: 12, 3: 5}, {1: 0, 2: 4, 3: 0})
    assert choice.established and choice.allowed == (1,)
    assert "rejected" in choice.standings[2].reason  # 4 of 16: the first rule it breaks
    assert "only 5" in choice.standings[3].reason


def test_with_none_established_the_fallback_ranks_by_standing_and_skips_quarantined() -> None:
    drones = {1: _drone(1, log10_p=(0.0, -3.0, 0.0, 0.0)), 2: _drone(2, faulty=True),
              3: _drone(3)}
    choice = choose_chasers(drones, [1, 2, 3, 9], {1: 3, 2: 50, 3: 2}, {})
    assert not choice.established and choice.allowed == (3, 1)  # 9: unknown, 2: faulty
    assert 9 not in choice.standings


def test_a_liar_sharing_few_tags_yet_is_left_out_even_by_the_fallback() -> None:
    # untested (its consistency test has not run): all p-values 0, many accepted
    drones = {1: _drone(1, shared=3), 2: _drone(2, shared=1), 4: _drone(4, shared=3)}
    choice = choose_chasers(drones, [1, 2, 4], {1: 4, 2: 40, 4: 4}, {})
    assert not choice.established and choice.allowed == (1, 4)
    assert "only 1 tags shared" in choice.standings[2].reason


def test_bad_config_is_refused() -> None:
    for bad in ({"min_accepted": -1}, {"min_shared_tags": -1}, {"max_rejected_frac": 1.5},
                {"min_log10_p": 0.5}):
        with pytest.raises(PlanningError, match="ChaserTrustConfig"):
            ChaserTrustConfig(**bad)  # type: ignore[arg-type]


@settings(derandomize=True, max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.floats(-6.0, 0.0), st.integers(0, 60),
                          st.integers(0, 20), st.integers(0, 3)), min_size=1, max_size=6))
def test_a_quarantined_drone_is_never_allowed_and_every_allowed_one_meets_the_rule(
        rows: list[tuple[bool, float, int, int, int]]) -> None:
    drones = {i + 1: _drone(i + 1, faulty=f, log10_p=(0.0, lp, 0.0, 0.0), minority=m,
                            shared=3 + m)
              for i, (f, lp, _a, _r, m) in enumerate(rows)}
    acc = {i + 1: a for i, (_f, _lp, a, _r, _m) in enumerate(rows)}
    rej = {i + 1: r for i, (_f, _lp, _a, r, _m) in enumerate(rows)}
    choice = choose_chasers(drones, drones, acc, rej)
    assert all(not drones[s].faulty for s in choice.allowed)
    cfg = ChaserTrustConfig()
    established = [s for s in drones if not drones[s].faulty and acc[s] >= cfg.min_accepted
                   and rej[s] <= cfg.max_rejected_frac * (acc[s] + rej[s])
                   and min(drones[s].trust_log10_p) >= cfg.min_log10_p
                   and drones[s].minority_keys == 0
                   and drones[s].consistency_dof // 3 >= cfg.min_shared_tags]
    if established:
        assert choice.established and sorted(choice.allowed) == sorted(established)
    else:
        assert not choice.established
        alive = [s for s in drones if not drones[s].faulty]
        most = max((drones[s].consistency_dof for s in alive), default=0)
        assert sorted(choice.allowed) == sorted(s for s in alive
                                                if drones[s].consistency_dof == most)
