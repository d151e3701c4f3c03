"""MergeLog and the /swarm/merge channel: merges recorded exactly, reused only on a match.

A merge of the synthetic swarm (tests/world_synth.py) is solved through a MergeLog; its
record goes through the channel's JSON and back, and a world build that reuses it must be
bit for bit the one that solved it. Any change to the merge's inputs (a keyframe, a GPS
prior, a mapping setting) must change its key, so a recording is never reused for another
question; a malformed record is refused by name.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from world_synth import ORIGIN, fleet_events

from droneswarm.logs import LogError
from droneswarm.logs.mergecodec import merge_from_json, merge_to_json
from droneswarm.mapping import MappingConfig
from droneswarm.swarm.supervisor import world_digest
from droneswarm.world.build import BuildSettings, _direct, build_world, merge_submaps
from droneswarm.world.mergelog import MergeLog, merge_key
from droneswarm.world.records import DroneInputs, DroneRecord

SETTINGS = BuildSettings()


def _inputs(n_ticks: int = 160) -> dict[int, DroneInputs]:
    records = {s: DroneRecord(s, MappingConfig(), ORIGIN) for s in (1, 2, 3)}
    for s, evs in fleet_events(n_ticks).items():
        for ev in evs:
            records[s].on_event(ev)
    return {s: r.inputs() for s, r in sorted(records.items())}


def _build(inputs: dict[int, DroneInputs], log: MergeLog) -> object:
    return build_world(inputs, origin=ORIGIN, fusion_config=SETTINGS.fusion,
                       mapping_config=SETTINGS.mapping, config=SETTINGS.world, version=1,
                       run_merge=log.wrap(_direct)).world


@pytest.fixture(scope="module")
def solved() -> tuple[dict[int, DroneInputs], object, list]:  # type: ignore[type-arg]
    inputs = _inputs()
    log = MergeLog()
    world = _build(inputs, log)
    records = log.drain()
    assert log.solved == len(records) >= 1 and log.reused == 0
    assert log.drain() == []  # drained once
    return inputs, world, records


def test_a_recorded_merge_reads_back_bit_for_bit_and_rebuilds_the_same_world(
    solved: tuple[dict[int, DroneInputs], object, list],  # type: ignore[type-arg]
) -> None:
    inputs, world, records = solved
    recorded = {}
    for rec in records:
        doc = json.loads(json.dumps(merge_to_json(rec)))  # as the channel stores it
        key, (res, why) = merge_from_json(doc)
        assert key == rec.key and why == rec.why
        assert res is not None and rec.result is not None
        for f in dataclasses.fields(res):
            a, b = getattr(res, f.name), getattr(rec.result, f.name)
            if isinstance(a, dict):
                assert list(a) == list(b), f.name  # same keys, same order
                for k in a:
                    if isinstance(a[k], dict):
                        assert list(a[k]) == list(b[k])
                        for j in a[k]:
                            np.testing.assert_array_equal(a[k][j], b[k][j])
                    elif isinstance(a[k], np.ndarray):
                        assert a[k].dtype == np.asarray(b[k]).dtype
                        assert a[k].tobytes() == np.asarray(b[k]).tobytes(), f.name
                    else:
                        assert a[k] == b[k]
            elif f.name == "constraints":
                assert [dataclasses.astuple(c)[:6] for c in a] == \
                    [dataclasses.astuple(c)[:6] for c in b]
                assert np.array_equal([c.chi2 for c in a], [c.chi2 for c in b],
                                      equal_nan=True)
            elif isinstance(a, float):
                assert a == b or (np.isnan(a) and np.isnan(b))
            else:
                assert a == b, f.name
        recorded[key] = (res, why)
    again = MergeLog(recorded)
    w2 = _build(inputs, again)
    assert again.reused == len(records) and again.solved == 0
    assert world_digest(w2) == world_digest(world)  # type: ignore[arg-type]
    assert all(r.reused for r in again.drain())


def test_a_merge_key_changes_with_any_of_its_inputs(
    solved: tuple[dict[int, DroneInputs], object, list],  # type: ignore[type-arg]
) -> None:
    inputs, _world, _records = solved
    subs = tuple(inputs[s].submap for s in sorted(inputs) if inputs[s].mapped)
    T = np.eye(4)
    priors = ((1, T, 0.05, 0.02, True),)
    cfg = MappingConfig()
    base = merge_key(subs, priors, cfg)
    assert base == merge_key(subs, ((1, T.copy(), 0.05, 0.02, True),), MappingConfig())
    poses = subs[0].kf_poses.copy()
    poses[-1, 0, 3] = np.nextafter(poses[-1, 0, 3], np.inf)  # one ulp of one keyframe
    moved = dataclasses.replace(subs[0], kf_poses=poses)
    T2 = T.copy()
    T2[2, 3] = 1e-9
    others = [
        merge_key((moved,) + subs[1:], priors, cfg),
        merge_key(subs[:-1], priors, cfg),  # a drone fewer
        merge_key(subs, ((1, T2, 0.05, 0.02, True),), cfg),
        merge_key(subs, ((1, T, 0.05000001, 0.02, True),), cfg),
        merge_key(subs, ((1, T, 0.05, 0.02, False),), cfg),
        merge_key(subs, (), cfg),
        merge_key(subs, priors, dataclasses.replace(cfg, keyframe_distance_m=
                                                    cfg.keyframe_distance_m + 0.5)),
    ]
    assert base not in others and len(set(others)) == len(others)


def test_a_recording_for_other_inputs_is_not_used_and_the_merge_is_solved() -> None:
    inputs = _inputs(120)
    log = MergeLog({"0" * 64: (None, "a recorded failure for inputs never seen")})
    res, why = log.wrap(_direct)(merge_submaps,
                                 tuple(inputs[s].submap for s in sorted(inputs)), (),
                                 SETTINGS.mapping)
    assert res is not None and why == ""
    assert log.reused == 0 and log.solved == 1
    (rec,) = log.drain()
    assert not rec.reused and rec.key != "0" * 64


def test_a_failed_merge_is_recorded_and_reused_as_a_failure() -> None:
    log = MergeLog()
    rec_fail = log.wrap(lambda fn, *a: (None, "map merge failed: test"))
    assert rec_fail(merge_submaps, (), (), SETTINGS.mapping) == (None, "map merge failed: test")
    (rec,) = log.drain()
    key, got = merge_from_json(json.loads(json.dumps(merge_to_json(rec))))
    again = MergeLog({key: got})
    assert again.wrap(_direct)(merge_submaps, (), (), SETTINGS.mapping) == \
        (None, "map merge failed: test")
    assert again.reused == 1


@pytest.mark.parametrize("doc", [
    {},
    {"key": "k", "why": ""},
    {"key": "k", "why": "", "result": {"world_from_local": [[1, {"dtype": "<f8"}]]}},
    {"key": "k", "why": "", "result": {"world_from_local": [[1, {
        "dtype": "<f8", "shape": [2], "b64": "AAAA"}]]}},  # 3 bytes, not 16
    {"key": "k", "why": "", "result": {"world_from_local": [[1, {
        "dtype": "|O", "shape": [1], "b64": "AAAAAAAAAAA="}]]}},  # not a numeric array
])
def test_a_malformed_recorded_merge_is_refused_by_name(doc: dict) -> None:  # type: ignore[type-arg]
    with pytest.raises(LogError, match="recorded merge"):
        merge_from_json(doc, "flight.mcap")
