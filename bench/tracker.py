"""Cost of one new observation in the target tracker (add, then estimate at the newest
time, as the world stream does after each batch) with 100 / 1k / 10k observations held.

Compares this checkout's TargetTracker with another version of tracker.py (default: the
one at git `main`, loaded from `git show`) in the same run, interleaved per seed. The
target is seen by three drones in turn every 0.1 s with 2% 30 m outliers; the new
observations come in time order (the common case) or, with --late, one in ten is older
than the processed tail.

    nice -n 10 .venv/bin/python bench/tracker.py [--sizes 100,1000,10000] [--seeds 0,1,2]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

from droneswarm.fusion import Contribution
from droneswarm.fusion import tracker as ours

R = np.diag([0.25, 0.25, 0.5])


def load_baseline(rev: str) -> ModuleType:
    """tracker.py at git revision rev, as a module beside this checkout's fusion package."""
    src = subprocess.run(["git", "show", f"{rev}:droneswarm/fusion/tracker.py"],
                         check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "tracker_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("tracker_baseline", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def observations(seed: int, n: int) -> list[Contribution]:
    """n sightings, 0.1 s apart, by drones 1..3 in turn, 2% of them 30 m off."""
    rng = np.random.default_rng(seed)
    p0, v0 = np.array([10.0, -5.0, -20.0]), np.array([2.0, 1.0, 0.0])
    out = []
    for i in range(n):
        t_us = 100_000 * (i + 1)
        z = p0 + v0 * t_us * 1e-6 + rng.multivariate_normal(np.zeros(3), R)
        if rng.random() < 0.02:
            z = z + rng.normal(0.0, 30.0, 3)
        out.append(Contribution.from_mean_cov(i % 3 + 1, i, t_us, "target", z, R))
    return out


def per_obs_ms(mod: ModuleType, held: list[Contribution], new: list[Contribution],
               late: bool) -> tuple[float, float]:
    """Median and largest ms of add + estimate(newest) over the new observations."""
    trk = mod.TargetTracker()
    for o in held:
        trk.add(o)
    trk.estimate(held[-1].time_us)
    costs = []
    newest = held[-1].time_us
    for k, o in enumerate(new):
        if late and k % 10 == 5:  # re-time it just before the processed tail
            o = Contribution.from_mean_cov(o.source, o.seq, newest - 50_000, "target",
                                           o.mean, o.cov)
        t0 = time.perf_counter()
        trk.add(o)
        newest = max(newest, o.time_us)
        trk.estimate(newest)
        costs.append(time.perf_counter() - t0)
    return 1000 * statistics.median(costs), 1000 * max(costs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000,10000")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--baseline", default="main", help="git revision of the baseline")
    ap.add_argument("--new", type=int, default=20, help="new observations timed per run")
    ap.add_argument("--late", action="store_true", help="one new observation in ten late")
    args = ap.parse_args(argv)
    base = load_baseline(args.baseline)
    seeds = [int(s) for s in args.seeds.split(",")]
    print(f"add + estimate per new observation, ms (median per run; range over seeds "
          f"{seeds}); late={args.late}")
    print(f"{'held':>7} {'this median':>17} {args.baseline + ' median':>19} {'speed-up':>9} "
          f"{'this max':>17} {args.baseline + ' max':>19}")
    for n in [int(s) for s in args.sizes.split(",")]:
        mine, theirs = [], []
        for seed in seeds:
            obs = observations(seed, n + args.new)
            held, new = obs[:n], obs[n:]
            mine.append(per_obs_ms(ours, held, new, args.late))
            # the baseline may re-filter everything per query: fewer timed observations
            theirs.append(per_obs_ms(base, held, new[:max(6, args.new * 100 // max(n, 1))],
                                     args.late))
        med_m, max_m = [m for m, _ in mine], [x for _, x in mine]
        med_t, max_t = [m for m, _ in theirs], [x for _, x in theirs]
        print(f"{n:>7} {min(med_m):7.3f}-{max(med_m):9.3f} {min(med_t):9.3f}-"
              f"{max(med_t):9.3f} {statistics.median(med_t) / statistics.median(med_m):8.0f}x "
              f"{min(max_m):7.3f}-{max(max_m):9.3f} {min(max_t):9.3f}-{max(max_t):9.3f}")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
