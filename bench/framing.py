"""Cost of framing a world version's new tag looks: `_world_obs_many` (the world stream's
batched framing) against `_world_obs` one look at a time (the code before), same run.

An adoption's catch-up frames every look since the merge's cut: at 64 drones after a
2-minute merge that was 41,711 looks. Seeded synthetic looks of N drones, half of them
with merged frames (per-keyframe corrections and covariances), half rigid (GPS); the bits
of both paths are compared on every run.

An ordinary version holds one or two looks per drone (128 at 64 drones); below
`build._BATCH_MIN_LOOKS` looks a drone is framed one by one, so those cost the same.

    nice -n 10 .venv/bin/python bench/framing.py [--looks 128,640,40000] [--drones 64]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402
from test_world_weights import CFG, _looks, _random_frame  # noqa: E402

from droneswarm.world.build import _world_obs, _world_obs_many  # noqa: E402


def _measure(n_looks: int, args: argparse.Namespace) -> bool:
    rng = np.random.default_rng(0)
    frames = {s: _random_frame(rng, s, args.keyframes if s % 2 else 0)
              for s in range(1, args.drones + 1)}
    rows = [(int(rng.integers(1, args.drones + 1)),
             replace(o, time_us=int(rng.integers(0, 1_000)) * 1_000), int(rng.integers(1, 50)))
            for o in _looks(rng, n_looks, noise=False)]
    print(f"{n_looks:,} looks of {args.drones} drones, CPU of one version's framing:")
    ok = True
    for run in range(args.runs):
        t = time.process_time()
        one = [_world_obs(o, frames[s], k, CFG) for s, o, k in rows]
        before = time.process_time() - t
        t = time.process_time()
        means, covs = _world_obs_many(rows, frames, CFG)
        now = time.process_time() - t
        same = (means.tobytes() == np.array([m for m, _c in one]).tobytes()
                and covs.tobytes() == np.array([c for _m, c in one]).tobytes())
        ok &= same
        print(f"  run {run}: batched {now * 1e3:.1f} ms, one by one {before * 1e3:.1f} ms "
              f"({before / max(now, 1e-9):.1f}x); same bits: {'yes' if same else 'NO'}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--looks", default="128,640,40000", help="comma-separated sizes")
    ap.add_argument("--drones", type=int, default=64)
    ap.add_argument("--keyframes", type=int, default=2_000, help="per merged frame")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    ok = True
    for n_looks in (int(x) for x in args.looks.split(",")):
        ok &= _measure(n_looks, args)
    if not ok:
        print("the batched framing gave other bits than the one-by-one path", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
