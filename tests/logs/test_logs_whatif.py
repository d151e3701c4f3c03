"""whatif_diff: a what-if replay says what changed, or that nothing did."""

from __future__ import annotations

import dataclasses

import numpy as np
from logs_fixtures import sample_world

from droneswarm.logs.whatif import SAME, settings_diff, whatif_diff


def test_identical_worlds_are_the_same_result() -> None:
    w = sample_world(3)
    d = whatif_diff(w, sample_world(3), {"a": {"b": 1}}, {"a": {"b": 1}})
    assert d.same_result and str(d) == SAME


def test_settings_change_with_the_same_result_says_both() -> None:
    d = whatif_diff(sample_world(), sample_world(), {"fusion": {"gate": 9.0}},
                    {"fusion": {"gate": 16.0}, "new": True})
    assert d.settings == ["fusion.gate: 9.0 -> 16.0", "new: (not set) -> True"]
    assert str(d).splitlines()[-1] == SAME


def test_moved_removed_added_rejections_and_trust_are_listed() -> None:
    a = sample_world()
    lms = dict(a.landmarks)
    first, second = sorted(lms)[:2]
    lms[first] = dataclasses.replace(lms[first], position_m=lms[first].position_m + [0.5, 0, 0],
                                     n_rejected=lms[first].n_rejected + 2)
    del lms[second]
    lms[99] = dataclasses.replace(lms[first], tag_id=99)
    drones = dict(a.drones)
    s = sorted(drones)[0]
    drones[s] = dataclasses.replace(drones[s], faulty=True, fault_evidence="12 outliers")
    b = dataclasses.replace(a, landmarks=lms, drones=drones,
                            rejected_observations=a.rejected_observations + 2)
    d = whatif_diff(a, b)
    assert not d.same_result
    text = str(d)
    assert f"landmark {first} moved 0.500 m" in text
    assert f"landmark {second} removed" in text and "landmark 99 added" in text
    assert d.rejections[0].endswith("observations rejected in all")
    assert f"drone {s} quarantined: 12 outliers" in text
    assert SAME not in text
    back = whatif_diff(b, a)
    assert f"drone {s} no longer quarantined" in str(back)


def test_a_move_below_tolerance_is_not_a_change() -> None:
    a = sample_world()
    t = sorted(a.landmarks)[0]
    lms = dict(a.landmarks)
    lms[t] = dataclasses.replace(lms[t], position_m=lms[t].position_m + np.array([1e-4, 0, 0]))
    assert whatif_diff(a, dataclasses.replace(a, landmarks=lms)).same_result
    assert settings_diff({"x": 1}, {}) == ["x: 1 -> (not set)"]
