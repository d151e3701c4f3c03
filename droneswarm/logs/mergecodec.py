"""The `/swarm/merge` channel: each pose-graph merge a run solved, exactly, as JSON.

One message per merge (droneswarm.world.mergelog.MergeRecord): the sha256 key of its
arguments, why it failed (or ""), and the MergeResult. Arrays are written as their dtype,
shape and little-endian bytes in base64, so a result reads back bit for bit (shapes of
empty arrays and integer dtypes included); dicts as [key, value] pairs in their order,
which downstream code iterates in. A log without the channel (older runs) simply has no
merges to reuse. Bad input raises LogError naming the field.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from droneswarm.logs.errors import LogError
from droneswarm.mapping import MergeResult
from droneswarm.mapping.results import ConstraintReport
from droneswarm.world.mergelog import MergeRecord, Solved

TOPIC_MERGE = "/swarm/merge"
SCHEMA_MERGE = "droneswarm.MergeResult"

_ARRAY_MAPS = ("world_from_local", "keyframe_poses_world", "keyframe_times_us",
               "landmarks_world", "landmark_cov", "latest_pose_cov")
_SCALARS = ("converged", "message", "incremental", "iterations", "final_error", "wall_time_s")


def _a(x: np.ndarray) -> dict[str, Any]:
    a = np.array(x, order="C", copy=None)  # C order; a 0-d array stays 0-d
    le = a.astype(a.dtype.newbyteorder("<"), copy=False)
    return {"dtype": le.dtype.str, "shape": list(a.shape),
            "b64": base64.b64encode(le.tobytes()).decode()}


def _from_a(d: Mapping[str, Any]) -> np.ndarray:
    dtype = np.dtype(str(d["dtype"]))
    if dtype.kind not in "fiub":
        raise ValueError(f"array dtype {dtype} is not numeric")
    raw = base64.b64decode(str(d["b64"]), validate=True)
    return np.frombuffer(raw, dtype=dtype).reshape([int(n) for n in d["shape"]]).copy()


def _scalar(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def merge_to_json(rec: MergeRecord) -> dict[str, Any]:
    """One MergeRecord as the channel's JSON document."""
    r = rec.result
    doc: dict[str, Any] = {"key": rec.key, "why": rec.why, "result": None}
    if r is None:
        return doc
    res: dict[str, Any] = {name: [[int(k), _a(v)] for k, v in getattr(r, name).items()]
                           for name in _ARRAY_MAPS}
    res["frame_known"] = [[int(k), bool(v)] for k, v in r.frame_known.items()]
    res["frame_reasons"] = [[int(k), str(v)] for k, v in r.frame_reasons.items()]
    res["observed_pose_cov"] = [[int(d), [[int(k), _a(c)] for k, c in per.items()]]
                                for d, per in r.observed_pose_cov.items()]
    res["constraints"] = [[c.kind, int(c.drone_id), int(c.item), int(c.other_drone), c.status,
                           c.reason, _a(np.asarray(c.chi2, dtype=float))]
                          for c in r.constraints]
    res["rejected_closures_per_drone"] = [[int(k), int(v)] for k, v in
                                          r.rejected_closures_per_drone.items()]
    for name in _SCALARS:
        v = _scalar(getattr(r, name))
        res[name] = _a(np.asarray(v, dtype=float)) if isinstance(v, float) else v
    doc["result"] = res
    return doc


def merge_from_json(doc: Mapping[str, Any], path: Path | str = "") -> tuple[str, Solved]:
    """(key, (result, why)) of one channel document; LogError when it is malformed."""
    try:
        key, why, res = str(doc["key"]), str(doc["why"]), doc["result"]
        if res is None:
            return key, (None, why)
        kw: dict[str, Any] = {name: {int(k): _from_a(v) for k, v in res[name]}
                              for name in _ARRAY_MAPS}
        kw["frame_known"] = {int(k): bool(v) for k, v in res["frame_known"]}
        kw["frame_reasons"] = {int(k): str(v) for k, v in res["frame_reasons"]}
        kw["observed_pose_cov"] = {int(d): {int(k): _from_a(c) for k, c in per}
                                   for d, per in res["observed_pose_cov"]}
        kw["constraints"] = [ConstraintReport(str(k), int(a), int(i), int(o), str(s), str(w),
                                              float(_from_a(c)))
                             for k, a, i, o, s, w, c in res["constraints"]]
        kw["rejected_closures_per_drone"] = {int(k): int(v) for k, v in
                                             res["rejected_closures_per_drone"]}
        for name in _SCALARS:
            v = res[name]
            kw[name] = float(_from_a(v)) if isinstance(v, dict) else v
        return key, (MergeResult(**kw), why)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise LogError(path, f"a recorded merge ({TOPIC_MERGE}) is malformed: {exc!r}") from None
