"""Optimizer runs that say whether they converged: batch LM and an ISAM2 session.

`solve_lm` continues LM from its best estimate when it hits its iteration cap, then tries
a chordal / LAGO start, and returns the lowest-error estimate with converged = False and
the why when none converged; it returns no estimate only when GTSAM raises (an
indeterminate system) or the error is not finite, and the caller then keeps its last good
estimate. `IsamSession` keeps one gtsam.ISAM2 and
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


def _lm(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, config: MappingConfig,
        max_iterations: int | None = None, continuations: int | None = None
        ) -> tuple[gtsam.Values, int, bool]:
    """LM from initial; continued from its own result up to lm_continuations more times
    while it hits the iteration cap (lm_max_iterations unless max_iterations is given).
    Returns (values, iterations, converged)."""
    cap = config.lm_max_iterations if max_iterations is None else max_iterations
    more = config.lm_continuations if continuations is None else continuations
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(cap)
    params.setRelativeErrorTol(config.lm_relative_error_tol)
    values, total = initial, 0
    for _ in range(1 + more):
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        values = opt.optimize()
        its = int(opt.iterations())
        total += its
        if its < cap:
            return values, total, True
    return values, total, False


def solve_lm_round(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                   config: MappingConfig, max_iterations: int) -> SolveOutcome:
    """At most max_iterations of LM, no continuation or fallback: the estimate of one
    verification round, which only has to be good enough to test constraints against
    (the merger solves the settled set out with solve_lm). converged = False when cut."""
    try:
        values, its, converged = _lm(graph, initial, config, max_iterations, 0)
    except RuntimeError as e:
        return SolveOutcome(None, False, f"LM failed: {str(e).strip()[:200]}", 0, math.nan)
    err = float(graph.error(values))
    if not math.isfinite(err):
        return SolveOutcome(None, False, "LM ended with a non-finite error", its, err)
    return SolveOutcome(values, converged, f"LM {'converged' if converged else 'stopped'} "
                        f"after {its} iterations", its, err)


def chordal_start(graph: gtsam.NonlinearFactorGraph, dim: int) -> gtsam.Values | None:
    """A chordal (3D, GTSAM InitializePose3) or LAGO (2D) start of the graph's poses, or
    None when GTSAM cannot build one (e.g. no pose factors, or landmarks it ignores)."""
    try:
        return (gtsam.lago.initialize(graph) if dim == 2
                else gtsam.InitializePose3.initialize(graph))
    except (RuntimeError, IndexError, ValueError):  # LAGO: diagonal noise only
        return None


def solve_lm(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
             config: MappingConfig, dim: int | None = None) -> SolveOutcome:
    """LM that does not give up at its cap: it continues from its best estimate, and when
    that still does not converge (and dim is given), also tries a chordal / LAGO start and
    keeps whichever ends lower. converged = False then, with the estimate and the why."""
    try:
        values, its, converged = _lm(graph, initial, config)
    except RuntimeError as e:
        return SolveOutcome(None, False, f"LM failed: {str(e).strip()[:200]}", 0, math.nan)
    err = float(graph.error(values))
    if not math.isfinite(err):
        return SolveOutcome(None, False, "LM ended with a non-finite error", its, err)
    if converged:
        return SolveOutcome(values, True, f"LM converged in {its} iterations", its, err)
    msg = f"LM did not converge in {its} iterations (error {err:.6g})"
    start = chordal_start(graph, dim) if dim is not None else None
    if start is not None:
        try:
            v2, its2, conv2 = _lm(graph, _merged(initial, start), config)
            err2 = float(graph.error(v2))
        except RuntimeError:
            err2, conv2 = math.inf, False
        if math.isfinite(err2) and err2 < err:
            values, err = v2, err2
            its += its2
            if conv2:
                return SolveOutcome(values, True, f"{msg}; converged from a chordal start "
                                    f"(error {err:.6g})", its, err)
            msg += f"; a chordal start reached error {err:.6g}"
        else:
            msg += "; a chordal start did no better"
    return SolveOutcome(values, False, f"{msg}; returned the best estimate", its, err)


def _merged(base: gtsam.Values, poses: gtsam.Values) -> gtsam.Values:
    """base with the keys poses holds replaced by poses' values."""
    out = gtsam.Values()
    for key in base.keys():
        if poses.exists(key):
            copy_key(out, poses, int(key))
        else:
            copy_key(out, base, int(key))
    return out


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
