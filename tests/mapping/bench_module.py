"""bench/posegraph.py loaded as a module, for the tests that use its split and scoring."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType
from typing import Any, NamedTuple

ROOT = Path(__file__).resolve().parents[2]


def load_bench() -> ModuleType:
    """The bench module (loaded once; later calls get the same module)."""
    if "bench_posegraph" in sys.modules:
        return sys.modules["bench_posegraph"]
    spec = importlib.util.spec_from_file_location("bench_posegraph", ROOT / "bench/posegraph.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_posegraph"] = mod
    spec.loader.exec_module(mod)
    return mod



class Scored(NamedTuple):
    ate_m: float
    precision: float
    recall: float
    result: Any  # the MergeResult
    rejected: set[tuple[str, int, int]]


def merger_of(sp: Any, config: Any) -> Any:
    """A MapMerger of config holding every submap of the bench split sp."""
    from droneswarm.mapping import MapMerger

    m = MapMerger(config)
    for s in sp.submaps:
        m.add_submap(s)
    return m


def merge_and_score(bench: ModuleType, sp: Any, ref: Any, k: int, dim: int) -> Scored:
    """ATE m against ref and precision / recall of rejection of the batch MapMerger on a
    bench split `sp` of k robots (and the result and rejected set they came from)."""
    import numpy as np

    r = merger_of(sp, bench.bench_config(dim)).optimize(incremental=False)
    assert r.converged, r.message
    est = np.concatenate([r.keyframe_poses_world[i] for i in range(k)])
    rejected = {("closure", c.drone_id, c.item) for c in r.rejected()}
    precision, recall = bench.pr(rejected, sp.outliers)
    return Scored(float(bench.ate_m(est, ref, dim)), precision, recall, r, rejected)
