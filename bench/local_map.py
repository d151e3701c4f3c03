"""LocalMap ingest cost: CPU per odometry sample, with one tag observation per 4 samples.

Every drone's LOCAL_POSITION_NED passes through LocalMap.add_odometry on the supervisor's
event loop (and again in `droneswarm replay`), so its cost is paid per sample per drone.
A seeded random walk (3 cm steps, 0.6 deg yaw steps, 10 Hz, 30,000 samples) is fed with a
tag observation every fourth sample; the best of --rounds runs (time.process_time) is
printed per checkout. --root DIR (repeatable) measures other checkouts in the same run,
interleaved, each in its own interpreter with DIR first on the path.

    .venv/bin/python bench/local_map.py
    .venv/bin/python bench/local_map.py --root /tmp/old-checkout
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def measure(n_samples: int, rounds: int) -> tuple[float, int]:
    """(best CPU us per sample, keyframes made) for the droneswarm first on sys.path."""
    import numpy as np

    from droneswarm.mapping import LocalMap

    rng = np.random.default_rng(0)
    pos = np.cumsum(rng.normal(0, 0.03, (n_samples, 3)), axis=0)
    yaw = np.cumsum(rng.normal(0, 0.01, n_samples))
    obs = [(k * 100_000 - 50_000, int(rng.integers(0, 12)), pos[k] + rng.normal(0, 3, 3),
            np.eye(3) * 0.04) for k in range(1, n_samples, 4)]
    best, n_kf = float("inf"), 0
    for _ in range(rounds):
        lm = LocalMap(1)
        j = 0
        t0 = time.process_time()
        for k in range(n_samples):
            lm.add_odometry(k * 100_000, pos[k].copy(), float(yaw[k]))
            if k % 4 == 1:
                lm.add_observation(*obs[j])
                j += 1
        best = min(best, time.process_time() - t0)
        n_kf = lm.n_keyframes
    return best / n_samples * 1e6, n_kf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=30_000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--root", action="append", type=Path, default=[],
                    help="another checkout to measure in the same run")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        us, n_kf = measure(args.samples, args.rounds)
        print(f"{us:.1f} {n_kf}")
        return
    roots = [ROOT, *args.root]
    print(f"LocalMap ingest: {args.samples} odometry samples + 1 observation per 4, best of "
          f"{args.rounds}, CPU us per sample")
    for rep in range(2):
        for root in roots:
            out = subprocess.run(
                [sys.executable, "-c", "import runpy, sys; sys.path.insert(0, sys.argv[1]); "
                 "sys.argv = [sys.argv[2], '--one', *sys.argv[3:]]; "
                 "runpy.run_path(sys.argv[0], run_name='__main__')",
                 str(root), str(Path(__file__).resolve()), "--samples", str(args.samples),
                 "--rounds", str(args.rounds)],
                capture_output=True, text=True, check=True).stdout.split()
            print(f"  run {rep + 1}  {root}: {float(out[0]):.1f} us per sample, "
                  f"{out[1]} keyframes")


if __name__ == "__main__":
    main()
