"""Who flies a dropped drone's survey region (droneswarm.jobs.fly.replan_drones).

Seen in a `make demo` run: drone 3 could not start its mission, and its region went to
drones [1, 2, 4], drone 2 being the quarantined liar, whose looks the map excludes: its
share of the region would have stayed unmapped."""

from __future__ import annotations

import numpy as np

from droneswarm.jobs.fly import replan_drones

HOMES = {s: np.array([float(s), 0.0, 0.0]) for s in (1, 2, 3, 4)}


def test_quarantined_drones_are_not_given_a_dropped_drones_region() -> None:
    rest, note = replan_drones(HOMES, {3}, [2])
    assert sorted(rest) == [1, 4]
    assert "quarantined drone [2] not given any of it" in note
    assert rest[1] is HOMES[1]


def test_nothing_is_said_when_no_one_left_is_quarantined() -> None:
    rest, note = replan_drones(HOMES, {3}, [3])  # the dropped one itself was quarantined
    assert sorted(rest) == [1, 2, 4] and note == ""
    rest, note = replan_drones(HOMES, set(), ())
    assert sorted(rest) == [1, 2, 3, 4] and note == ""


def test_only_quarantined_drones_left_still_fly_it_and_it_is_said() -> None:
    rest, note = replan_drones(HOMES, {1, 3}, [2, 4])
    assert sorted(rest) == [2, 4]
    assert "only quarantined drones [2, 4] are left" in note


def test_every_drone_lost_leaves_no_one() -> None:
    rest, note = replan_drones(HOMES, {1, 2, 3, 4}, [2])
    assert rest == {} and note == ""
