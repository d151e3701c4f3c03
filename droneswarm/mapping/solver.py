"""Optimizer runs that say whether they converged: batch LM and an ISAM2 session.

`solve_lm` returns the estimate with converged = False (and why) when LM hits its
iteration cap, ends with a non-finite error, or GTSAM raises (an indeterminate system);
the caller then keeps its last good estimate. `IsamSession` keeps one gtsam.ISAM2 and
updates it with the difference between the factors it holds and the factors wanted,
by canonical factor id, so a submap delta is an incremental update, not a re-solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam

from droneswarm.mapping.config import MappingConfig


@dataclass
class SolveOutcome:
    values: gtsam.Values | None
    converged: bool
    message: str
    iterations: int
    error: float


def solve_lm(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
             config: MappingConfig) -> SolveOutcome:
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.lm_max_iterations)
    params.setRelativeErrorTol(config.lm_relative_error_tol)
    try:
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
        values = opt.optimize()
    except RuntimeError as e:
        return SolveOutcome(None, False, f"LM failed: {str(e).strip()[:200]}", 0, math.nan)
    err = float(graph.error(values))
    its = int(opt.iterations())
    if not math.isfinite(err):
        return SolveOutcome(None, False, "LM ended with a non-finite error", its, err)
    if its >= config.lm_max_iterations:
        return SolveOutcome(values, False, f"LM did not converge in {its} iterations "
                            f"(error {err:.6g})", its, err)
    return SolveOutcome(values, True, f"LM converged in {its} iterations", its, err)


class IsamSession:
    """One ISAM2 instance plus the canonical ids of the factors it holds."""

    def __init__(self, config: MappingConfig) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(config.isam_relinearize_threshold)
        params.relinearizeSkip = 1
        self.isam = gtsam.ISAM2(params)
        self.config = config
        self.index: dict[tuple, int] = {}

    def keys(self) -> gtsam.Values:
        return self.isam.calculateEstimate()

    def update(self, wanted: list[tuple[tuple, gtsam.NonlinearFactor]],
               initial: gtsam.Values) -> SolveOutcome:
        """Make the held factors equal `wanted`; new keys take their guess from initial."""
        want_ids = {fid for fid, _ in wanted}
        remove = [i for fid, i in self.index.items() if fid not in want_ids]
        new = gtsam.NonlinearFactorGraph()
        new_ids = []
        held = self.isam.getLinearizationPoint()
        new_keys: set[int] = set()
        for fid, f in wanted:
            if fid in self.index:
                continue
            new.add(f)
            new_ids.append(fid)
            for k in f.keys():
                if not held.exists(k):
                    new_keys.add(int(k))
        theta = gtsam.Values()
        for k in sorted(new_keys):
            copy_key(theta, initial, k)
        try:
            res = self.isam.update(new, theta, remove)
            for fid in [fid for fid in self.index if fid not in want_ids]:
                del self.index[fid]
            for fid, i in zip(new_ids, res.getNewFactorsIndices(), strict=True):
                self.index[fid] = int(i)
            for _ in range(self.config.isam_extra_updates):
                self.isam.update()
            values = self.isam.calculateEstimate()
        except RuntimeError as e:
            return SolveOutcome(None, False, f"ISAM2 failed: {str(e).strip()[:200]}", 0,
                                math.nan)
        err = float(self.isam.getFactorsUnsafe().error(values))
        if not math.isfinite(err):
            return SolveOutcome(None, False, "ISAM2 ended with a non-finite error", 0, err)
        return SolveOutcome(values, True, "ISAM2 updated", 1 + self.config.isam_extra_updates,
                            err)


def copy_key(dst: gtsam.Values, src: gtsam.Values, key: int) -> None:
    """Copy one pose (Pose2 / Pose3) or tag (Point3) value of droneswarm's key scheme."""
    if gtsam.Symbol(key).chr() == ord("l"):
        dst.insert(key, src.atPoint3(key))
        return
    try:
        dst.insert(key, src.atPose3(key))
    except RuntimeError:
        dst.insert(key, src.atPose2(key))
