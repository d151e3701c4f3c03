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

from world_synth import epoch_merge_args

from droneswarm.logs.mergecodec import merge_to_json
from droneswarm.world.build import merge_submaps
from droneswarm.world.mergelog import MergeRecord, Solved


def _args() -> tuple:  # type: ignore[type-arg]
    args = epoch_merge_args(4, 150, 1)
    priors = args[1]
    assert priors and len(priors) < len(args[0])  # GPS priors and GPS-denied drones both
    return args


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
