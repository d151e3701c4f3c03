"""Multi-robot pose-graph benchmark: split public g2o graphs among K robots, add outliers.

Protocol (issues 6 and 13, as in the multi-robot SLAM literature):
1. read the graph: a name in ../shared/data/posegraph (or $DRONESWARM_SHARED_DATA/posegraph),
   any g2o / TORO file given with --graph, or a file of the installed gtsam's Data folder
   given by name with --gtsam-data (both repeatable), in place; what the reader repaired
   or refused is printed (a file it refuses is reported and skipped; TORO 3D edges without
   information get the identity, counted); a cell with more robots than vertices is
   reported and skipped;
2. reference = the outlier-free centralized optimum: LM over every edge of the file from
   each of the composed-odometry, chordal and (2D) LAGO starts, the lowest cost wins (all
   costs printed);
3. split the vertices (in id order) into K consecutive trajectories, one per robot; each
   robot's part lives in its own frame (a random rigid transform per robot) and starts
   from its own odometry (across a gap in the odometry, from the file's vertices); edges
   inside a robot are odometry / intra-robot closures (known inliers), the odometry edge
   from one robot's last pose to the next one's first is an inter-robot odometry edge
   (known, as odometry is), every other edge between robots is an inter-robot closure
   (for a baseline older than inter-robot odometry, --baseline-no-links, those edges are
   closures too); --no-own-closures drops the intra-robot closures first (robots that
   never revisit their own path; the reference is solved again per K);
4. add outliers: random closures between random pose pairs of different robots with random
   relative poses (translation uniform in +-10 m per axis, rotation uniform), a fraction p
   of all inter-robot closures, fixed seeds;
5. every method starts from the same robust frame alignment (droneswarm.mapping's PCM
   consensus + Umeyama) and is scored by ATE RMSE against the reference (after a rigid
   alignment), precision / recall of outlier rejection (outlier = positive class), wall
   time and CPU time (process_time, all threads; alignment included);
6. every wrong decision is judged against the reference (bench/reference_check.py): a
   rejected true closure that the file's other edges reject too (deleted-residual chi2 at
   the reference over the merge's gate), an accepted injected one within the stated noise
   (innovation chi2 under the gate); a seed whose every wrong decision is of these kinds
   is counted in the 'amb' column and named on a '# ... ambiguous' line with the robots'
   pose counts: its reference does not decide it, the cell is kept, not hidden. A seed
   over 0.05 m of ATE whose poses the file's own edges find no worse than the reference
   (chi2 excess under chi2(1, 0.99): reference_check.UNDECIDED_CHI2) is counted in 'ate?'
   and named on a '# ... ATE undecided' line.
Methods: ours (droneswarm.mapping.MapMerger, batch), base (the MapMerger of another
checkout, --baseline-root DIR, run by bench/merge_worker.py in a subprocess on the same
splits), lm (plain LM, no robustness), gnc (GTSAM GncLMOptimizer with TLS, odometry +
intra closures as known inliers), dcs (DCS kernel on inter-robot closures).

    python bench/posegraph.py --datasets intel --K 3 --p 0.5 --seeds 2   # about a minute
    python bench/posegraph.py --graph my.g2o --methods ours base --baseline-root /tmp/old
    python bench/posegraph.py --gtsam-data w100.graph --gtsam-data pose3example-grid.txt \
        --methods ours   # held out: graphs nobody tuned on
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.merge_worker import MergeWorker  # noqa: E402
from bench.reference_check import UNDECIDED_CHI2, ReferenceModel, Verdict  # noqa: E402
from droneswarm.mapping import MapMerger, MappingConfig, MappingError, Submap, read_g2o  # noqa: E402,E501
from droneswarm.mapping import factors as F  # noqa: E402
from droneswarm.mapping.g2o import PoseGraphData  # noqa: E402
from droneswarm.mapping.geometry import from_gtsam, to_gtsam, umeyama, yaw_pose  # noqa: E402
from droneswarm.mapping.initialization import initial_poses  # noqa: E402
from droneswarm.mapping.problem import MergeProblem  # noqa: E402
from droneswarm.mapping.solver import solve_lm  # noqa: E402
from droneswarm.mapping.submap import EdgeKind  # noqa: E402

DATASETS = ("M3500", "intel", "CSAIL", "torus3D", "parking-garage",  # tuned on these
            "FR079", "kitti_00", "manhattan", "ais2klinik", "cubicle", "sphere2500")  # checked
TUNED = DATASETS[:5]
METHODS = ("ours", "base", "lm", "gnc", "dcs")


def data_dir() -> Path:
    env = os.environ.get("DRONESWARM_SHARED_DATA")
    base = Path(env) if env else ROOT.parent / "shared" / "data"
    return base / "posegraph"


VARIANTS = {  # verification policies compared by --variant (see the README)
    "nominal": {"adaptive_gate": False, "leave_one_out": False},
    "nominal+loo": {"adaptive_gate": False, "leave_one_out": True},
    "adaptive": {"adaptive_gate": True, "leave_one_out": False},
    "adaptive+loo": {"adaptive_gate": True, "leave_one_out": True},
}
VARIANT = "default"


OVERRIDES: dict[str, object] = {}  # --config KEY=VALUE


def bench_config(dim: int) -> MappingConfig:
    """The merge configuration the benchmark uses (datasets are not gravity-aligned)."""
    extra = {**VARIANTS.get(VARIANT, {}), **OVERRIDES}
    return MappingConfig(gravity_aligned=False, compute_marginals=False, **extra)


def reference_starts(text: str) -> tuple[str, ...]:
    """--reference-starts: a comma-separated subset of REFERENCE_STARTS."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in REFERENCE_STARTS]
    if not names or bad:
        raise argparse.ArgumentTypeError(
            f"--reference-starts {text!r}: need one or more of {', '.join(REFERENCE_STARTS)}")
    return names


def parse_override(text: str) -> tuple[str, object]:
    """KEY=VALUE of a MappingConfig field, VALUE typed as the field's default."""
    key, sep, value = text.partition("=")
    defaults = MappingConfig()
    if not sep or not hasattr(defaults, key):
        raise argparse.ArgumentTypeError(f"--config {text!r}: need KEY=VALUE, KEY a "
                                         "MappingConfig field")
    kind = type(getattr(defaults, key))
    if kind is bool:
        if value.lower() not in ("true", "false", "1", "0"):
            raise argparse.ArgumentTypeError(f"--config {text!r}: {key} is true or false")
        return key, value.lower() in ("true", "1")
    try:
        return key, kind(value)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--config {text!r}: {e}") from e


# -- reference and split --
REFERENCE_STARTS = ("odometry", "chordal", "lago")


def reference(data: PoseGraphData, starts: tuple[str, ...] = REFERENCE_STARTS
              ) -> tuple[np.ndarray, dict[str, float], str, dict[str, str]]:
    """(N, 4, 4) outlier-free centralized optimum (poses in id order), the cost reached
    from each start (of starts; LAGO only in 2D), the winning start (lowest final cost),
    and why each start that gave no cost failed."""
    ids = sorted(data.poses)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(F.prior(ids[0], data.poses[ids[0]], 1e-6, 1e-6, data.dim))
    for i, j, rel, cov in data.edges:
        graph.add(F.between(i, j, rel, F.gaussian(cov), data.dim))
    cfg = MappingConfig(lm_max_iterations=500)
    starts = tuple(n for n in starts if n != "lago" or data.dim == 2)
    costs: dict[str, float] = {}
    failed: dict[str, str] = {}
    best: tuple[float, str, gtsam.Values] | None = None
    for name in starts:
        try:
            guess = initial_poses(name, ids, data.edges, data.dim)
        except MappingError as e:
            costs[name] = float("nan")
            failed[name] = str(e)
            continue
        shift = data.poses[ids[0]] @ np.linalg.inv(guess[ids[0]])
        values = gtsam.Values()
        for i in ids:
            values.insert(i, to_gtsam(shift @ guess[i], data.dim))
        out = solve_lm(graph, values, cfg)
        costs[name] = out.error if out.values is not None else float("nan")
        if out.values is None:
            failed[name] = f"LM from it gave no estimate: {out.message}"
        if out.values is not None and (best is None or out.error < best[0]):
            best = (out.error, name, out.values)
    if best is None:
        raise RuntimeError("reference solve failed from every start")
    get = best[2].atPose2 if data.dim == 2 else best[2].atPose3
    return np.array([from_gtsam(get(i)) for i in ids]), costs, best[1], failed


def random_transform(rng: np.random.Generator, dim: int, shift_m: float) -> np.ndarray:
    if dim == 2:
        return yaw_pose(np.r_[rng.uniform(-shift_m, shift_m, 2), 0.0], rng.uniform(-np.pi, np.pi))
    q = rng.normal(size=4)
    t = np.eye(4)
    t[:3, :3] = gtsam.Rot3.Quaternion(*(q / np.linalg.norm(q))).matrix()
    t[:3, 3] = rng.uniform(-shift_m, shift_m, 3)
    return t


def random_rel(rng: np.random.Generator, dim: int) -> np.ndarray:
    t = random_transform(rng, dim, 10.0)
    return t


def without_own_closures(data: PoseGraphData, k: int) -> PoseGraphData:
    """data with every closure that split(data, k, ...) would give a robot within its own
    trajectory dropped (odometry and the closures between robots kept): each robot then
    flies once and never revisits its own path, so its own graph measures nothing of the
    stated covariances' scale (--no-own-closures)."""
    _, index, bounds, robot = robots(data, k)
    edges = [e for e in data.edges
             if index[e[1]] == index[e[0]] + 1 or robot[index[e[0]]] != robot[index[e[1]]]]
    return dataclasses.replace(data, edges=edges)


def robots(data: PoseGraphData, k: int
           ) -> tuple[list[int], dict[int, int], list[int], np.ndarray]:
    """How split() gives the vertices to k robots: the ids in order, each id's index,
    bounds (robot r owns indices bounds[r] .. bounds[r+1]-1) and each index's robot (n,)."""
    ids = sorted(data.poses)
    index = {v: n for n, v in enumerate(ids)}
    n = len(ids)
    bounds = [round(i * n / k) for i in range(k + 1)]
    return ids, index, bounds, np.searchsorted(bounds, np.arange(n), side="right") - 1


@dataclass
class Split:
    submaps: list[Submap]
    bounds: list[int]  # robot r owns vertices bounds[r] .. bounds[r+1]-1
    outliers: set[tuple[str, int, int]]  # constraint ids of the injected closures
    n_inter: int


def split(data: PoseGraphData, k: int, p: float, seed: int,
          inter_odometry: bool = True) -> Split:
    """K robots over the vertices in id order (see the module docstring, step 3-4)."""
    rng = np.random.default_rng([seed, k, int(round(p * 100))])
    ids, index, bounds, robot = robots(data, k)
    odom = {}
    for i, j, rel, _ in data.edges:
        if index[j] == index[i] + 1:
            odom.setdefault((index[i], index[j]), rel)
    extent = float(np.ptp(np.array([t[:3, 3] for t in data.poses.values()]), axis=0).max())
    per: dict[int, dict[str, list]] = {r: {k_: [] for k_ in ("kind", "frm", "td", "to", "rel",
                                                              "cov")} for r in range(k)}
    n_inter = 0
    inter_covs = []

    def add(r: int, kind: int, a: int, td: int, b: int, rel: np.ndarray,
            cov: np.ndarray) -> int:
        e = per[r]
        e["kind"].append(kind)
        e["frm"].append(a)
        e["td"].append(td)
        e["to"].append(b)
        e["rel"].append(rel)
        e["cov"].append(cov)
        return len(e["kind"]) - 1

    for vi, vj, rel, cov in data.edges:
        i, j = index[vi], index[vj]
        ri, rj = int(robot[i]), int(robot[j])
        sequential = j == i + 1
        kind = (EdgeKind.ODOMETRY if sequential and (ri == rj or inter_odometry)
                else EdgeKind.CLOSURE)
        add(ri, kind, i - bounds[ri], rj, j - bounds[rj], rel, cov)
        if ri != rj and not sequential:  # the same outliers whatever inter_odometry is
            n_inter += 1
            inter_covs.append(cov)
    outliers = set()
    n_out = int(round(p / (1.0 - p) * n_inter)) if p < 1 else 0
    cov_out = np.median(np.array(inter_covs), axis=0) if inter_covs else np.eye(
        3 if data.dim == 2 else 6)
    for _ in range(n_out):
        ri, rj = rng.choice(k, size=2, replace=False)
        a = int(rng.integers(bounds[ri], bounds[ri + 1]))
        b = int(rng.integers(bounds[rj], bounds[rj + 1]))
        e = add(int(ri), EdgeKind.CLOSURE, a - bounds[ri], int(rj), b - bounds[rj],
                random_rel(rng, data.dim), cov_out)
        outliers.add(("closure", int(ri), e))
    submaps = []
    for r in range(k):
        frame = random_transform(rng, data.dim, extent)
        poses = [frame @ data.poses[ids[bounds[r]]]]
        for i in range(bounds[r], bounds[r + 1] - 1):
            rel = odom.get((i, i + 1))
            if rel is None:  # a gap in the odometry: the file's vertices bridge it
                rel = np.linalg.inv(data.poses[ids[i]]) @ data.poses[ids[i + 1]]
            poses.append(poses[-1] @ rel)
        e = per[r]
        submaps.append(Submap(
            drone_id=r, version=1, dim=data.dim,
            kf_times_us=np.arange(len(poses), dtype=np.int64),
            kf_poses=np.array(poses), edge_kind=np.array(e["kind"]),
            edge_from=np.array(e["frm"]), edge_to_drone=np.array(e["td"]),
            edge_to=np.array(e["to"]), edge_rel=np.array(e["rel"]),
            edge_cov=np.array(e["cov"])))
    return Split(submaps, bounds, outliers, n_inter)


# -- scoring --
def ate_m(est: np.ndarray, ref: np.ndarray, dim: int) -> float:
    """RMSE of positions after the best rigid alignment of est (N, 4, 4) onto ref."""
    if not np.all(np.isfinite(est)):
        return float("inf")
    t = umeyama(est[:, :3, 3], ref[:, :3, 3], yaw_only=dim == 2)
    moved = est[:, :3, 3] @ t[:3, :3].T + t[:3, 3]
    return float(np.sqrt(np.mean(np.sum((moved - ref[:, :3, 3]) ** 2, axis=1))))


def pr(rejected: set, outliers: set) -> tuple[float, float]:
    tp = len(rejected & outliers)
    precision = tp / len(rejected) if rejected else 1.0
    recall = tp / len(outliers) if outliers else 1.0
    return precision, recall


@dataclass
class Run:
    ate_m: float
    precision: float
    recall: float
    time_s: float  # wall
    cpu_s: float  # process_time of the merge (all threads; the machine's load inflates wall)
    ok: bool
    verdict: Verdict | None = None  # its wrong decisions judged against the reference
    # 2 x (cost - the reference's) on the outlier-free graph, for runs over 0.05 m of ATE
    chi2_excess: float = float("nan")

    @property
    def ate_undecided(self) -> bool:
        """ATE over 0.05 m, yet the file's own edges find the estimate no worse than the
        reference (ReferenceModel.chi2_excess under UNDECIDED_CHI2, chi2(1, 0.99))."""
        return self.ate_m > 0.05 and self.chi2_excess <= UNDECIDED_CHI2


def _stack(values: gtsam.Values, sp: Split, dim: int) -> np.ndarray:
    get = values.atPose2 if dim == 2 else values.atPose3
    return np.array([from_gtsam(get(F.pose_key(r, i - sp.bounds[r])))
                     for r in range(len(sp.bounds) - 1)
                     for i in range(sp.bounds[r], sp.bounds[r + 1])])


def run_ours(sp: Split, dim: int) -> tuple[np.ndarray, set, bool]:
    m = MapMerger(bench_config(dim))
    for s in sp.submaps:
        m.add_submap(s)
    res = m.optimize(incremental=False)
    if len(res.keyframe_poses_world) < len(sp.submaps):  # failed with no estimate to keep
        n = sp.bounds[-1]
        return np.full((n, 4, 4), np.nan), set(), False
    est = np.concatenate([res.keyframe_poses_world[r] for r in range(len(sp.submaps))])
    rejected = {("closure", c.drone_id, c.item) for c in res.constraints
                if c.kind == "closure" and c.status == "rejected"}
    return est, rejected, res.converged


BASELINE: MergeWorker | None = None


def run_base(sp: Split, dim: int) -> tuple[np.ndarray, set, bool, float, float]:
    if BASELINE is None:
        raise SystemExit("method base needs --baseline-root DIR")
    poses, rejected, ok, dt, cpu = BASELINE.merge(
        sp.submaps, {"gravity_aligned": False, "compute_marginals": False})
    if poses is None:
        return np.full((sp.bounds[-1], 4, 4), np.nan), set(), False, dt, cpu
    return np.concatenate(poses), rejected, ok, dt, cpu


def run_baseline(method: str, sp: Split, dim: int) -> tuple[np.ndarray, set, bool]:
    cfg = bench_config(dim)
    m = MapMerger(cfg)
    for s in sp.submaps:
        m.add_submap(s)
    prob: MergeProblem = m.problem()
    everything = set(prob.provisional)
    kernel = "dcs" if method == "dcs" else "none"
    wanted = prob.factors(everything, kernel)
    graph = gtsam.NonlinearFactorGraph()
    known = []
    for idx, (fid, f) in enumerate(wanted):
        graph.add(f)
        if fid[0] != "closure":
            known.append(idx)
    initial = prob.initial_values(everything)
    ok = True
    if method == "gnc":
        params = gtsam.GncLMParams()
        params.setLossType(gtsam.GncLossType.TLS)
        params.setKnownInliers(known)
        opt = gtsam.GncLMOptimizer(graph, initial, params)
        values = opt.optimize()
        weights = np.asarray(opt.getWeights())
        rejected = {wanted[i][0] for i in range(len(wanted)) if weights[i] < 0.5}
    else:
        out = solve_lm(graph, initial, cfg)
        ok = out.converged
        values = out.values if out.values is not None else initial
        chi = prob.chi2(values)
        gate = prob.gate(prob.dof)
        rejected = {c for c in everything if chi[c] > gate} if method == "dcs" else set()
    return _stack(values, sp, dim), rejected, ok


def run(method: str, sp: Split, ref: np.ndarray, dim: int,
        model: ReferenceModel | None = None) -> Run:
    t0, c0 = time.perf_counter(), time.process_time()
    if method == "ours":
        est, rejected, ok = run_ours(sp, dim)
    elif method == "base":
        est, rejected, ok, dt, cpu = run_base(sp, dim)
    else:
        est, rejected, ok = run_baseline(method, sp, dim)
    if method != "base":
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    prec, rec = pr(rejected, sp.outliers)
    verdict = (model.judge(sp.submaps, sp.bounds, sp.outliers, rejected)
               if model is not None else None)
    ate = ate_m(est, ref, dim)
    excess = model.chi2_excess(est) if model is not None and ate > 0.05 else float("nan")
    return Run(ate, prec, rec, dt, cpu, ok, verdict, excess)


def world_table(seeds: list[int]) -> None:
    """Synthetic 4-drone GPS-denied world (tests/mapping/synthetic.py): before / after merge.

    before: each drone's own odometry with an oracle rigid fit to truth (drift only), tags
    from the drones' own views under those fits, averaged; after: the merged map under one
    rigid fit for the whole swarm. "wrong" runs make drone 3 mislabel every tag.
    """
    sys.path.insert(0, str(ROOT / "tests" / "mapping"))
    from synthetic import make_world

    def fit_rmse(est: np.ndarray, true: np.ndarray) -> tuple[float, np.ndarray]:
        t = umeyama(est, true, yaw_only=True)
        moved = est @ t[:3, :3].T + t[:3, 3]
        return float(np.sqrt(np.mean(np.sum((moved - true) ** 2, axis=1)))), t

    print("synthetic world (4 drones, 12 tags, 60 s, GPS-denied): RMSE in m")
    print(f"{'seed':>4s} {'case':6s} {'ATE before':>10s} {'ATE after':>9s} {'tags before':>11s} "
          f"{'tags after':>10s} {'rejected per drone':>20s} {'merge s':>7s}")
    for seed in seeds:
        for wrong in (None, 3):
            w = make_world(seed, wrong_tags_drone=wrong)
            m = MapMerger(MappingConfig())
            before_sq, tag_views = [], {}
            for d, lm in w.maps.items():
                lm.flush()
                sub = lm.submap()
                m.add_submap(sub.to_bytes())
                true = np.array([w.true_pose_at(d, int(t))[:3, 3] for t in sub.kf_times_us])
                err, t = fit_rmse(sub.kf_poses[:, :3, 3], true)
                if d != wrong:
                    before_sq.append(err**2)
                for k, tag, pos in zip(sub.obs_kf, sub.obs_tag, sub.obs_pos_m, strict=True):
                    local = sub.kf_poses[k][:3, :3] @ pos + sub.kf_poses[k][:3, 3]
                    tag_views.setdefault(int(tag), []).append(t[:3, :3] @ local + t[:3, 3])
            tags = sorted(t for t in tag_views if t in w.tags_world)
            tb = np.sqrt(np.mean([np.sum((np.mean(tag_views[t], axis=0) - w.tags_world[t]) ** 2)
                                  for t in tags]))
            t0 = time.perf_counter()
            r = m.optimize(incremental=False)
            dt = time.perf_counter() - t0
            honest = [d for d in w.maps if d != wrong and r.frame_known[d]]
            est = np.concatenate([r.keyframe_poses_world[d][:, :3, 3] for d in honest])
            true = np.concatenate([[w.true_pose_at(d, int(t))[:3, 3]
                                    for t in r.keyframe_times_us[d]] for d in honest])
            ate_after, t = fit_rmse(est, true)
            lt = sorted(r.landmarks_world)
            moved = np.array([t[:3, :3] @ r.landmarks_world[x] + t[:3, 3] for x in lt])
            ta = np.sqrt(np.mean(np.sum((moved - np.array([w.tags_world[x] for x in lt])) ** 2,
                                        axis=1)))
            rej = ",".join(f"{d}:{n}" for d, n in sorted(r.rejected_closures_per_drone.items()))
            print(f"{seed:4d} {'wrong' if wrong else 'clean':6s} "
                  f"{np.sqrt(np.mean(before_sq)):10.3f} {ate_after:9.3f} {tb:11.3f} {ta:10.3f} "
                  f"{rej:>20s} {dt:7.2f}", flush=True)


def gtsam_data_dir() -> Path:
    """The Data folder shipped with the installed gtsam wheel."""
    return Path(gtsam.__file__).resolve().parent / "Data"


def gtsam_data(name: str) -> Path:
    """NAME in the installed gtsam's Data folder; argparse error naming what is there."""
    path = gtsam_data_dir() / name
    if not path.is_file():
        known = sorted(p.name for p in gtsam_data_dir().glob("*")
                       if p.suffix in (".g2o", ".graph", ".txt"))
        raise argparse.ArgumentTypeError(f"--gtsam-data {name!r}: not in {gtsam_data_dir()} "
                                         f"(pose-graph-like files there: {', '.join(known)})")
    return path


def graphs(args: argparse.Namespace) -> list[tuple[str, Path]]:
    out = [(name, data_dir() / f"{name}.g2o") for name in args.datasets]
    out += [(Path(g).stem, Path(g)) for g in args.graph]
    out += [(g.stem, g) for g in args.gtsam_data]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", nargs="*", default=None, choices=DATASETS,
                    help=f"names in {data_dir()} (default: all of them unless --graph)")
    ap.add_argument("--graph", action="append", default=[], metavar="FILE",
                    help="any g2o / TORO file (repeatable)")
    ap.add_argument("--gtsam-data", action="append", default=[], type=gtsam_data,
                    metavar="NAME", help="a file of the installed gtsam's Data folder, by "
                    "name, e.g. w10000.graph (repeatable)")
    ap.add_argument("--K", nargs="+", type=int, default=[3, 5])
    ap.add_argument("--p", nargs="+", type=float, default=[0.0, 0.3, 0.5, 0.7, 0.9])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0 .. N-1 per cell")
    ap.add_argument("--seed-list", nargs="+", type=int, default=None)
    ap.add_argument("--methods", nargs="+", default=["ours", "lm", "dcs"], choices=METHODS)
    ap.add_argument("--baseline-root", type=Path, default=None,
                    help="a checkout whose droneswarm/ is the 'base' method")
    ap.add_argument("--baseline-no-links", action="store_true",
                    help="the baseline predates inter-robot odometry edges: give it the "
                         "robot-boundary odometry edges as closures")
    ap.add_argument("--gnc-max-seeds", type=int, default=None,
                    help="run gnc on only the first N seeds of each cell (it is slow)")
    ap.add_argument("--verbose", action="store_true", help="one line per run")
    ap.add_argument("--variant", default="default", choices=["default", *VARIANTS],
                    help="verification policy of 'ours' (default: MappingConfig's)")
    ap.add_argument("--config", action="append", default=[], type=parse_override,
                    metavar="KEY=VALUE", help="a MappingConfig field for 'ours' (repeatable)")
    ap.add_argument("--reference-starts", default=",".join(REFERENCE_STARTS),
                    type=reference_starts, metavar="A,B",
                    help="the starts the reference optimum is the best of (default: all "
                         "three; on gtsam's w20000 LM from odometry runs past 10 CPU "
                         "minutes, from chordal 7 s)")
    ap.add_argument("--no-own-closures", action="store_true",
                    help="drop every closure within one robot's trajectory (per K; the "
                         "reference is solved again on what is left): robots that never "
                         "revisit their own path")
    ap.add_argument("--world", action="store_true",
                    help="the synthetic 4-drone world table instead of the g2o datasets")
    args = ap.parse_args(argv)
    if args.datasets is None:
        args.datasets = [] if args.graph or args.gtsam_data else list(DATASETS)
    global VARIANT, BASELINE
    VARIANT = args.variant
    OVERRIDES.update(dict(args.config))
    seeds = args.seed_list if args.seed_list is not None else list(range(args.seeds))
    print(f"# {' '.join(sys.argv)}")
    if args.world:
        world_table(seeds)
        return 0
    if "base" in args.methods:
        if args.baseline_root is None:
            ap.error("method base needs --baseline-root DIR")
        BASELINE = MergeWorker(args.baseline_root)
    try:
        table(args, seeds)
    finally:
        if BASELINE is not None:
            BASELINE.close()
    return 0


def _reference_of(name: str, data: PoseGraphData, args: argparse.Namespace
                  ) -> tuple[np.ndarray, ReferenceModel]:
    """The reference optimum of data and its model, with the lines that say how."""
    t0 = time.perf_counter()
    ref, costs, start, failed = reference(data, args.reference_starts)
    cost_s = ", ".join(f"{k} {v:.6g}" for k, v in costs.items())
    print(f"# {name}: reference from the {start} start (cost from each start: {cost_s}; "
          f"{time.perf_counter() - t0:.1f} s){'' if name in TUNED else '  [not tuned on]'}",
          flush=True)
    for k_, why in failed.items():
        print(f"#   {name}: the {k_} start failed: {why}", flush=True)
    return ref, ReferenceModel(data, ref, MappingConfig().chi2_quantile)


def table(args: argparse.Namespace, seeds: list[int]) -> None:
    print(f"{'dataset':15s} {'K':>2s} {'p':>4s} {'method':6s} {'n':>3s} "
          f"{'ATE med':>8s} {'ATE max':>8s} {'<=.05':>6s} {'prec med':>8s} {'prec min':>8s} "
          f"{'rec med':>7s} {'rec min':>7s} {'t med s':>7s} {'t max s':>7s} {'cpu med':>7s} "
          f"{'cpu max':>7s} {'amb':>3s} {'ate?':>4s}")
    print("# amb: seeds whose every wrong decision the reference does not decide either (a "
          "true closure the file's other edges reject, or an injected one they accept, at "
          "the stated covariances and the merge's chi2 gate); '# ... ambiguous' lines say "
          "which")
    print("# ate?: seeds whose ATE is over 0.05 m but whose poses the file's own edges find "
          "no worse than the reference's (chi2 excess under chi2(1 dof, 0.99) = "
          f"{UNDECIDED_CHI2:.2f}): the reference does not decide their ATE either; "
          "'# ... ATE undecided' lines name them")
    for name, path in graphs(args):
        try:
            data = read_g2o(path, strict=False, unit_information=True)
        except MappingError as e:
            print(f"# {name}: refused by the reader: {e}", flush=True)
            continue
        print(f"# {name}: {data.summary()}", flush=True)
        for msg in (data.errors + data.refused)[:3]:
            print(f"#   {msg}")
        whole = data
        solved: dict[int, tuple[PoseGraphData, np.ndarray, ReferenceModel]] = {}
        for k in args.K:
            if k > len(whole.poses):
                print(f"# {name}: K={k} skipped: {len(whole.poses)} vertices for {k} robots",
                      flush=True)
                continue
            key = k if args.no_own_closures else 0  # (one reference unless edges differ)
            if key not in solved:
                data = without_own_closures(whole, k) if args.no_own_closures else whole
                if args.no_own_closures:
                    print(f"# {name} K={k}: own closures dropped, {len(whole.edges)} -> "
                          f"{len(data.edges)} edges", flush=True)
                solved[key] = (data, *_reference_of(name, data, args))
            data, ref, model = solved[key]
            for p in args.p:
                splits = {s: split(data, k, p, s) for s in seeds}
                for method in args.methods:
                    use = seeds
                    if method == "gnc" and args.gnc_max_seeds is not None:
                        use = seeds[: args.gnc_max_seeds]
                    runs = []
                    for s in use:
                        sp = (splits[s] if method != "base" or not args.baseline_no_links
                              else split(data, k, p, s, False))
                        r = run(method, sp, ref, data.dim, model)
                        runs.append(r)
                        if args.verbose:
                            print(f"  {name} K={k} p={p} {method} seed={s}: ATE {r.ate_m:.4f} "
                                  f"P {r.precision:.4f} R {r.recall:.4f} {r.time_s:.2f}s "
                                  f"cpu {r.cpu_s:.2f}s"
                                  f"{'' if r.ok else ' (not converged)'}", flush=True)
                    if not runs:
                        continue
                    a = np.array([r.ate_m for r in runs])
                    pc = np.array([r.precision for r in runs])
                    rc = np.array([r.recall for r in runs])
                    ts = np.array([r.time_s for r in runs])
                    cs = np.array([r.cpu_s for r in runs])
                    print(f"{name:15s} {k:2d} {p:4.1f} {method:6s} {len(runs):3d} "
                          f"{np.median(a):8.4f} {a.max():8.4f} {np.mean(a <= 0.05):6.2f} "
                          f"{np.median(pc):8.4f} {pc.min():8.4f} {np.median(rc):7.4f} "
                          f"{rc.min():7.4f} {np.median(ts):7.2f} {ts.max():7.2f} "
                          f"{np.median(cs):7.2f} {cs.max():7.2f} "
                          f"{sum(1 for r in runs if r.verdict and r.verdict.ambiguous):3d} "
                          f"{sum(1 for r in runs if r.ate_undecided):4d}",
                          flush=True)
                    sizes = "/".join(str(b - a) for a, b in zip(splits[use[0]].bounds,
                                                               splits[use[0]].bounds[1:],
                                                               strict=False))
                    for s, r in zip(use, runs, strict=True):
                        if r.ate_undecided:
                            print(f"#   {name} K={k} p={p} {method} seed {s} ATE undecided: "
                                  f"{r.ate_m:.3f} m from the reference at a chi2 excess of "
                                  f"{r.chi2_excess:.4g}", flush=True)
                        if r.verdict is not None and r.verdict.ambiguous:
                            print(f"#   {name} K={k} p={p} {method} seed {s} ambiguous "
                                  f"(robots' poses {sizes}): {r.verdict.describe()}",
                                  flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
