"""The demo (`droneswarm fly`, default scenario) over several seeds: the ranges README states.

Each seed flies the whole job in this process (fleet and supervisor together, the sitl
speed-up of the settings) and is scored against the simulator's ground truth:

- liar: the drones quarantined (the default scenario's liar is drone 2);
- tags: median fused error over tags seen by GPS drones and over tags seen only by
  GPS-denied drones (their alignment comes from the pose-graph merge);
- fused vs own: each honest drone's own map against the fused one, RMS over its tags;
- frame error: each merged (GPS-denied) drone's trajectory in the world frame against the
  true one (ATE over its keyframes, no re-fit): the error its tags inherit;
- target track error, bytes shared vs raw, wall time.

    .venv/bin/python bench/demo_seeds.py --seeds 0,1,2,3,4 [--set sim.speedup=20]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from droneswarm.jobs.fly import FlightResult, FlyRequest, fly
from droneswarm.settings import SwarmSettings
from droneswarm.swarm.swarm import FleetSpec


def score(r: FlightResult) -> dict[str, object]:
    """One run's figures. A tag counts as a GPS drones' tag when the best single honest
    drone on it flew with GPS (a GPS drone that saw it is far better than a GPS-denied
    one), else as a GPS-denied drones' tag."""
    w = r.build.world
    gps = {s for s, fr in r.build.frames.items() if fr.kf_times_us is None}  # GPS frames
    errs_gps = [row.error_m for row in r.summary.landmarks
                if row.error_m is not None and row.best_single_drone in gps]
    errs_denied = [row.error_m for row in r.summary.landmarks
                   if row.error_m is not None and row.best_single_drone not in gps]
    gps_cm = 100 * statistics.median(errs_gps) if errs_gps else float("nan")
    denied_cm = 100 * statistics.median(errs_denied) if errs_denied else float("nan")
    frame_cm = {d.sysid: 100 * d.ate_after_m for d in r.summary.drones
                if d.frame == "merged" and d.ate_after_m is not None}
    return {
        "faulty": list(w.faulty_drones),
        "denied_over_gps": denied_cm / gps_cm,
        "frame_err_cm": frame_cm,
        "frame_err_max_cm": max(frame_cm.values(), default=float("nan")),
        "gps_tag_median_cm": gps_cm,
        "denied_tag_median_cm": denied_cm,
        "fused_vs_own": {s.sysid: (100 * s.solo_rms_m, 100 * s.fused_rms_m)
                         for s in r.summary.solo},
        "beats_every_drone": r.summary.fused_beats_every_drone,
        "never_worse": r.summary.fused_never_worse,
        "target_m": dict(r.summary.target_errors_m),
        "raw_over_shared": r.summary.bytes_raw / max(1, r.summary.bytes_shared),
        "landmarks": len(w.landmarks),
    }


async def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0,1,2", help="comma-separated sitl seeds")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            settings = SwarmSettings().override([f"sim.seed={seed}", *args.overrides])
            t0 = time.monotonic()
            r = await fly(FlyRequest(FleetSpec(sim=4), settings, logs_root=Path(tmp),
                                     name=f"seed{seed}"))
            row = {"seed": seed, "wall_s": time.monotonic() - t0, **score(r)}
            rows.append(row)
            own = " ".join(f"d{s} {a:.1f}/{b:.1f}" for s, (a, b) in
                           sorted(row["fused_vs_own"].items()))  # type: ignore[attr-defined]
            tgt = " ".join(f"{v:.2f}" for v in row["target_m"].values())  # type: ignore[attr-defined]
            frame = " ".join(f"d{s} {v:.1f}" for s, v in
                             sorted(row["frame_err_cm"].items()))  # type: ignore[attr-defined]
            print(f"seed {seed}: faulty {row['faulty']} | tags GPS "
                  f"{row['gps_tag_median_cm']:.1f} cm, GPS-denied "
                  f"{row['denied_tag_median_cm']:.1f} cm ({row['denied_over_gps']:.1f}x) | "
                  f"merged frames cm {frame} | "
                  f"own/fused cm {own} | "
                  f"beats all: {row['beats_every_drone']} | never worse: "
                  f"{row['never_worse']} | target {tgt} m | "
                  f"raw/shared {row['raw_over_shared']:.1f}x | {row['wall_s']:.0f} s", flush=True)

    def rng(key: str) -> str:
        vals = [float(r[key]) for r in rows if np.isfinite(float(r[key]))]  # type: ignore[arg-type]
        return f"{min(vals):.1f}-{max(vals):.1f}" if vals else "-"

    flagged = sum(1 for r in rows if r["faulty"] == [2])
    beats = sum(1 for r in rows if r["beats_every_drone"])
    never_worse = sum(1 for r in rows if r["never_worse"])
    within = sum(float(r["denied_over_gps"]) <= 3.0 for r in rows)  # type: ignore[arg-type]
    print(f"\n{len(rows)} seeds: liar (drone 2) flagged alone in {flagged}; "
          f"GPS drones' tags {rng('gps_tag_median_cm')} cm, GPS-denied drones' tags "
          f"{rng('denied_tag_median_cm')} cm (median per run), their ratio "
          f"{rng('denied_over_gps')} (<= 3 in {within}); merged frames' error (worst drone) "
          f"{rng('frame_err_max_cm')} cm; fused beats every honest drone's own map in "
          f"{beats}, never worse than any in {never_worse}; wall {rng('wall_s')} s")
    return 0 if flagged == len(rows) else 1


if __name__ == "__main__":
    sys.exit(asyncio.run(main(sys.argv[1:])))
