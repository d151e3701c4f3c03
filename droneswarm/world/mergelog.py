"""MergeLog: every pose-graph merge a run solves, keyed by its inputs, and reused on replay.

The robust batch merge (`build.merge_submaps`: GTSAM solves) is the one step of a world
version that costs seconds, and a pure function of its arguments (the submaps, the GPS
frame priors and the mapping settings). A MergeLog wraps the runner a world build calls
the merge through (`wrap`): it records each merge as a `MergeRecord` (the sha256 of the
arguments' exact bytes and the result), for the supervisor to log, and when it was given
the merges a recorded run solved it returns the recorded result for arguments whose key
matches instead of solving again (a key that does not match is solved and counted). So a
replay that reuses merges still rebuilds everything after them, and checks bit for bit
that each merge was asked the same question; only the solve itself is taken on trust.

Thread-safe: merges run in the stream's merge thread, records are drained in the loop.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from droneswarm.mapping import MappingConfig, MergeResult, Submap

Solved = tuple[MergeResult | None, str]  # a merge's result, or None and why it failed
MergeRunner = Callable[..., Solved]  # runs fn(*args) -> Solved: here, in a process, ...

_SUBMAP_ARRAYS = ("kf_times_us", "kf_poses", "edge_kind", "edge_from", "edge_to_drone",
                  "edge_to", "edge_rel", "edge_cov", "obs_kf", "obs_tag", "obs_pos_m",
                  "obs_cov_m2")


@dataclass(frozen=True)
class MergeRecord:
    """One merge: the key of its arguments, its result, and whether it was reused."""

    key: str
    result: MergeResult | None
    why: str
    reused: bool


def _array(h: hashlib._Hash, a: np.ndarray) -> None:
    a = np.array(a, order="C", copy=None)  # C order; a 0-d array stays 0-d
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def merge_key(submaps: tuple[Submap, ...], priors: tuple[tuple[object, ...], ...],
              mapping_config: MappingConfig) -> str:
    """sha256 of a merge's arguments (as `build.merge_submaps` takes them), exact bytes."""
    h = hashlib.sha256(b"droneswarm merge 1\n")
    h.update(json.dumps(dataclasses.asdict(mapping_config), sort_keys=True,
                        default=repr).encode())
    for sub in submaps:
        h.update(f"submap {sub.drone_id} {sub.version} {sub.base_version} {sub.dim} "
                 f"{sub.kf_start} {sub.raw_nbytes}\n".encode())
        for name in _SUBMAP_ARRAYS:
            _array(h, getattr(sub, name))
    for prior in priors:
        sysid, T, sigma_m, sigma_rad, every = prior
        h.update(f"prior {sysid} {float(sigma_m).hex()} {float(sigma_rad).hex()} "  # type: ignore[arg-type]
                 f"{bool(every)}\n".encode())
        _array(h, np.asarray(T, dtype=float))
    return h.hexdigest()


class MergeLog:
    """See the module docstring. recorded: key -> the merge a recorded run solved."""

    def __init__(self, recorded: Mapping[str, Solved] | None = None) -> None:
        self._recorded = dict(recorded or {})
        self._lock = threading.Lock()
        self._new: list[MergeRecord] = []
        self.reused = 0  # merges answered from the recording
        self.solved = 0  # merges solved here (no recording, or a key it does not hold)

    def wrap(self, run: MergeRunner) -> MergeRunner:
        """A runner that records (and, given a recording, reuses) what `run` solves."""

        def merged(fn: Callable[..., Solved], *args: object) -> Solved:
            key = merge_key(*args)  # type: ignore[arg-type]
            hit = self._recorded.get(key)
            out = hit if hit is not None else run(fn, *args)
            with self._lock:
                self._new.append(MergeRecord(key, out[0], out[1], hit is not None))
                if hit is not None:
                    self.reused += 1
                else:
                    self.solved += 1
            return out

        return merged

    def drain(self) -> list[MergeRecord]:
        """The merges finished since the last drain, in the order they finished."""
        with self._lock:
            out, self._new = self._new, []
        return out
