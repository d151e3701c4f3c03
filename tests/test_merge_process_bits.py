"""A merge solved in the merge process is the merge solved here, bit for bit.

The supervisor solves its background merges in a spawned process (`WorldStream
merge_process`) and a replay without --fast solves them again in its own; the world
versions match only if both give the same bits. With the tag factors stepped by
`mapping.solver.levenberg_marquardt` (Python-driven LM), this holds: the merge of the
synthetic swarm (tests/world_synth.py) in a spawned process and in this one agree in
every array, and a second solve here agrees too (nothing in it depends on state left
by an earlier solve).
"""

from __future__ import annotations

import dataclasses
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

from world_synth import ORIGIN, fleet_events

from droneswarm.logs.mergecodec import merge_to_json
from droneswarm.mapping import MappingConfig
from droneswarm.world.build import BuildSettings, _merge, gps_frame, merge_submaps
from droneswarm.world.mergelog import MergeRecord, Solved
from droneswarm.world.records import DroneRecord


def _args() -> tuple:  # type: ignore[type-arg]
    build = BuildSettings()
    records = {s: DroneRecord(s, MappingConfig(), ORIGIN) for s in range(1, 5)}
    for s, evs in fleet_events(150, 1, 4).items():
        for ev in evs:
            records[s].on_event(ev)
    inputs = {s: r.inputs() for s, r in sorted(records.items())}
    cfg = build.world
    gps = {s: g for s in inputs if (g := gps_frame(inputs[s].gps_offsets_m,
                                                   cfg.gps_min_samples,
                                                   cfg.gps_frame_min_sigma_m)) is not None}
    assert gps and len(gps) < len(inputs)  # GPS priors and GPS-denied drones both
    got: list[tuple] = []  # type: ignore[type-arg]
    _merge(inputs, gps, build.mapping, cfg, frozenset(),
           lambda _fn, *a: got.append(a) or (None, ""))  # type: ignore[func-returns-value]
    return got[0]


def _doc(solved: Solved) -> dict:  # type: ignore[type-arg]
    res, why = solved
    assert res is not None, why
    res = dataclasses.replace(res, wall_time_s=0.0)  # the one field that is a clock
    return merge_to_json(MergeRecord("k", res, why, False))


def test_merge_process_and_here_give_the_same_bits() -> None:
    args = _args()
    here = _doc(merge_submaps(*args))
    with ProcessPoolExecutor(max_workers=1,
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        there = _doc(pool.submit(merge_submaps, *args).result(timeout=50))
    assert there == here
    assert _doc(merge_submaps(*args)) == here
    assert here["result"]["landmark_cov"]  # marginals were read out (not an empty merge)
