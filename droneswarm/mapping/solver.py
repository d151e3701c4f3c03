"""Optimizer runs that say whether they converged: batch LM and an ISAM2 session.

The batch LM is GTSAM's algorithm stepped from Python (`levenberg_marquardt`: with the
landmark CustomFactors, gtsam's own optimizer costs factors x variables per iteration).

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
import sys
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import from_gtsam, to_gtsam
from droneswarm.mapping.initialization import chordal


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
    Returns (values, iterations, converged). A graph with CustomFactors (tag observations)
    is stepped by `levenberg_marquardt`; one without (pose graphs) by gtsam's optimizer,
    which builds its damped systems in C++ and is the faster there."""
    cap = config.lm_max_iterations if max_iterations is None else max_iterations
    more = config.lm_continuations if continuations is None else continuations
    run = levenberg_marquardt if has_custom_factors(graph) else gtsam_levenberg_marquardt
    values, total = initial, 0
    for _ in range(1 + more):
        values, its = run(graph, values, cap, config.lm_relative_error_tol)
        total += its
        if its < cap:
            return values, total, True
    return values, total, False


def has_custom_factors(graph: gtsam.NonlinearFactorGraph) -> bool:
    """Whether any factor of graph is a Python CustomFactor."""
    return any(isinstance(graph.at(i), gtsam.CustomFactor) for i in range(graph.size()))


def gtsam_levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                              max_iterations: int, relative_error_tol: float
                              ) -> tuple[gtsam.Values, int]:
    """gtsam.LevenbergMarquardtOptimizer with its default parameters: (values, iterations)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(relative_error_tol)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    values = opt.optimize()
    return values, int(opt.iterations())


def _damped(linear: gtsam.GaussianFactorGraph, dims: list[tuple[int, int]],
            lam: float) -> gtsam.GaussianFactorGraph:
    """linear plus sqrt(lam) I delta = 0 on every variable (key, dimension), in key order."""
    damped = linear.clone()
    models = {d: gtsam.noiseModel.Isotropic.Sigma(d, 1.0 / math.sqrt(lam))
              for d in sorted({d for _, d in dims})}
    eye = {d: np.eye(d) for d in models}
    zero = {d: np.zeros(d) for d in models}
    for key, d in dims:
        damped.push_back(gtsam.JacobianFactor(key, eye[d], zero[d], models[d]))
    return damped


def levenberg_marquardt(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                        max_iterations: int, relative_error_tol: float
                        ) -> tuple[gtsam.Values, int]:
    """GTSAM's Levenberg-Marquardt (its default parameters: lambda from 1e-5, factor 10,
    up to 1e5; COLAMD ordering of `graph`; multifrontal Cholesky; model fidelity 1e-3;
    absolute error tol 1e-5), driven from Python. Returns (values, iterations).

    Why not gtsam.LevenbergMarquardtOptimizer: the landmark factors are CustomFactors,
    and a CustomFactor called on a Values that C++ owns (the optimizer's state) gets a
    copy of the whole Values, every factor, every linearization and error: a merge cost
    n_observations x n_variables, quadratic in the flight (16 drones at 60 s: a 4,565
    factor LM iteration 1.2 s CPU, of which the linear algebra is 0.03 s). Here every Values
    the factors see is one Python holds, so they get it by reference. The steps are
    GTSAM's (LevenbergMarquardtOptimizer::tryLambda, NonlinearOptimizer's loop and
    convergence test), with the same C++ linearize, elimination, retract and error.
    Raises RuntimeError as GTSAM does (e.g. a factor that cannot be linearized).
    """
    lam, factor, upper = 1e-5, 10.0, 1e5
    min_fidelity, abs_tol = 1e-3, 1e-5
    ordering = gtsam.Ordering.ColamdNonlinearFactorGraph(graph)
    values = initial
    error = float(graph.error(values))
    its = 0
    if error <= 0.0 or max_iterations <= 0:
        return values, its
    dims = sorted((int(k), int(d)) for k, d in values.dims().items())  # retract keeps them
    while True:
        current = error
        linear = graph.linearize(values)
        while True:  # tryLambda until it returns true
            success, stop = False, False
            new_values, new_error, fidelity = values, math.inf, 0.0
            try:
                delta = _damped(linear, dims, lam).optimize(ordering)
                solved = True
            except RuntimeError:
                solved = False
            if solved:
                old_lin = float(linear.error(gtsam.VectorValues.Zero(delta)))
                new_lin = float(linear.error(delta))
                lin_change = old_lin - new_lin
                if lin_change >= 0:
                    new_values = values.retract(delta)
                    new_error = float(graph.error(new_values))
                    cost_change = error - new_error
                    if lin_change > sys.float_info.epsilon * old_lin:
                        fidelity = cost_change / lin_change
                        success = fidelity > min_fidelity
                    if abs(cost_change) < relative_error_tol * error:
                        stop = True
            if success:
                values, error = new_values, new_error
                lam = max(0.0, lam / factor)
                its += 1
                break
            if stop:
                break
            lam *= factor
            if lam >= upper:
                break
        if not (its < max_iterations and not _converged(relative_error_tol, abs_tol,
                                                         current, error)
                and math.isfinite(current)):
            return values, its


def _converged(relative_tol: float, absolute_tol: float, current: float,
               new: float) -> bool:
    """NonlinearOptimizer's checkConvergence (error tol 0)."""
    if new <= 0.0:
        return True
    decrease = current - new
    return (relative_tol > 0 and decrease / current <= relative_tol) or decrease <= absolute_tol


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
    elif dim is not None:
        msg += "; GTSAM could not build a chordal start"
    return SolveOutcome(values, False, f"{msg}; returned the best estimate", its, err)


_BETWEEN = (gtsam.BetweenFactorPose2, gtsam.BetweenFactorPose3)
_PRIOR = (gtsam.PriorFactorPose2, gtsam.PriorFactorPose3)


def chordal_second_start(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                         error: float, dim: int, config: MappingConfig
                         ) -> SolveOutcome | None:
    """LM on graph from a chordal start of its between factors (priors ignored by the
    start, held by LM), aligned on the lowest key of values; the outcome when it converges
    to an error lower than `error` (values' own) by more than config.second_start_margin
    times max(error, 1) (numerical noise at an optimum is no second answer), else None.
    None too when graph holds any factor but pose betweens and priors (tag observations,
    attitude factors: the start would ignore what fixes them), or the start or LM fails.

    A merge grows its estimate round by round from the frames' alignment; where a drone
    was bent far before the closures that hold it were admitted, LM from there can settle
    in another basin than the same graph reaches from a chordal start (gtsam's w20000, K=3
    p 0, every closure accepted: error 295.3 against 221.2, drone 2 28 m off)."""
    edges = []
    for i in range(graph.size()):
        f = graph.at(i)
        if isinstance(f, _BETWEEN):
            ends = f.keys()
            model: Any = f.noiseModel()
            if not hasattr(model, "covariance"):  # a robust kernel: not a plain Gaussian
                return None
            edges.append((int(ends[0]), int(ends[1]), from_gtsam(f.measured()),
                          np.asarray(model.covariance(), dtype=np.float64)))
        elif not isinstance(f, _PRIOR):
            return None
    keys = sorted(int(k) for k in values.keys())
    if not edges or not keys:
        return None
    try:
        start = chordal(keys, edges, dim)
    except (MappingError, RuntimeError, np.linalg.LinAlgError):
        return None
    get = values.atPose2 if dim == 2 else values.atPose3
    shift = from_gtsam(get(keys[0])) @ np.linalg.inv(start[keys[0]])
    initial = gtsam.Values()
    for k in keys:
        initial.insert(k, to_gtsam(shift @ start[k], dim))
    try:
        v2, its, converged = _lm(graph, initial, config)
    except RuntimeError:
        return None
    err2 = float(graph.error(v2))
    if not (converged and math.isfinite(err2)
            and err2 < error - config.second_start_margin * max(error, 1.0)):
        return None
    return SolveOutcome(v2, True, f"LM converged in {its} iterations from a chordal start "
                        f"(error {err2:.6g}, against {error:.6g} from the rounds' estimate)",
                        its, err2)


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
