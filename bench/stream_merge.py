"""Incremental mapping, measured: what a new world version costs as the flight grows.

A synthetic swarm (tests/world_synth.py: GPS and GPS-denied drones with rotated frames,
six tags, 10 Hz odometry) is fed to DroneRecords; every `--every-s` of flight three ways
of bringing the merged map up to date are timed (CPU s of this thread):

  batch   a fresh MapMerger over every submap, optimize(incremental=False): what every
          world build did before streaming (and what the background epoch merge does);
  isam2   one persistent MapMerger fed the submap deltas, optimize(incremental=True)
          (GTSAM ISAM2 inside the mapping library);
  stream  WorldStream.step, stepped every 0.2 s of flight with a background merge
          started every 2 s (adopted 2 s later): the CPU of the version at the row's
          time (new contributions framed by the last epoch's frames, keyframes newer
          than the merge placed by odometry). The merges run in their own thread and
          are not in this figure: they are the batch column, every 2 s.

    .venv/bin/python bench/stream_merge.py --drones 4,16 --duration-s 60

With --merge-at-s T1,T2 it measures instead what one background merge costs at those
flight times (the robust batch merge `build.merge_submaps` with the GPS frame priors, as
the world stream's epoch runs it), each in bench/merge_worker.py over this checkout and,
with --baseline-root DIR, over another checkout, interleaved in the same run: CPU s of
the merge process (process_time), the largest difference between the two results'
keyframe positions, and whether the keyframe poses (4, 4) are bit-identical.

    .venv/bin/python bench/stream_merge.py --drones 16,64 --merge-at-s 60,120 \
        --baseline-root /tmp/base
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.merge_worker import MergeWorker  # noqa: E402
from droneswarm.mapping import MapMerger, MappingConfig  # noqa: E402
from droneswarm.world.build import BuildSettings  # noqa: E402
from droneswarm.world.records import DroneRecord  # noqa: E402
from droneswarm.world.stream import WorldStream  # noqa: E402
from tests.world_synth import ORIGIN, PERIOD_US, epoch_merge_args, fleet_events  # noqa: E402


def cpu(fn: Callable[[], object]) -> float:
    t0 = time.thread_time()
    fn()
    return time.thread_time() - t0


def run(n: int, duration_s: float, every_s: float, version_s: float = 0.2,
        merge_s: float = 2.0) -> list[tuple[float, float, float, float]]:
    ticks = int(duration_s * 1e6 / PERIOD_US)
    events = fleet_events(ticks, 0, n)
    records = {s: DroneRecord(s, MappingConfig(), ORIGIN) for s in events}
    isam = MapMerger(MappingConfig())
    sent: dict[int, int] = {}
    rows = []
    step_ticks = int(every_s * 1e6 / PERIOD_US)
    version_ticks = max(1, int(version_s * 1e6 / PERIOD_US))
    merge_ticks = max(1, int(merge_s * 1e6 / PERIOD_US))
    pos = dict.fromkeys(events, 0)
    with WorldStream(ORIGIN, BuildSettings()) as stream:
        version = 0
        for t in range(version_ticks, ticks + 1, version_ticks):
            for s, evs in events.items():  # every drone up to tick t
                while pos[s] < len(evs) and evs[pos[s]].time_us < t * PERIOD_US:
                    records[s].on_event(evs[pos[s]])
                    pos[s] += 1
            inputs = {s: r.inputs() for s, r in sorted(records.items())}
            version += 1
            merge_now = t % merge_ticks == 0
            if merge_now and stream.merge_pending:
                stream.step(inputs, version=version, adopt=True)  # a version that adopts
                version += 1
            c_step = cpu(lambda inputs=inputs, version=version, m=merge_now: stream.step(
                inputs, version=version, start_merge=m))
            if t % step_ticks:
                continue

            def batch(inputs: dict = inputs) -> None:  # type: ignore[type-arg]
                m = MapMerger(MappingConfig())
                for s in sorted(inputs):
                    if inputs[s].mapped:
                        m.add_submap(inputs[s].submap)
                m.optimize(incremental=False)

            def isam2() -> None:
                for s in sorted(records):
                    lm = records[s].local_map
                    if lm.version > sent.get(s, 0):
                        isam.add_submap(lm.delta_since(sent.get(s, 0)))
                        sent[s] = lm.version
                isam.optimize(incremental=True)

            rows.append((t * PERIOD_US / 1e6, cpu(batch), cpu(isam2), c_step))
    return rows


def merge_args(n: int, t_s: float, seed: int = 0) -> tuple:  # type: ignore[type-arg]
    """The arguments of the epoch merge of the synthetic swarm's first t_s of flight."""
    return epoch_merge_args(n, int(t_s * 1e6 / PERIOD_US), seed)


def _merge_cpu(worker: MergeWorker, args: tuple) -> tuple[list | None, float]:  # type: ignore[type-arg]
    """(keyframe poses per submap or None, CPU s) of merge_submaps(*args) in worker."""
    submaps, priors, config = args
    poses, _rejected, _ok, _dt, cpu = worker.merge(submaps, dataclasses.asdict(config), priors)
    return poses, cpu


def merge_cpu(sizes: list[int], times_s: list[float], baseline: Path | None,
              runs: int, seeds: list[int]) -> None:
    print("| drones | flight s | seed | run | merge CPU s, this code | merge CPU s, baseline | "
          "max pose difference m | poses bit-identical |")
    print("|---|---|---|---|---|---|---|---|")
    here = MergeWorker(ROOT)
    base = MergeWorker(baseline) if baseline is not None else None
    try:
        for n, t_s, seed in ((n, t, sd) for n in sizes for t in times_s for sd in seeds):
            args = merge_args(n, t_s, seed)
            for r in range(runs):
                poses, cpu = _merge_cpu(here, args)
                b_cpu, diff, same = float("nan"), float("nan"), "-"
                if base is not None:
                    b_poses, b_cpu = _merge_cpu(base, args)
                    if poses is not None and b_poses is not None:
                        diff = max(float(np.max(np.abs(a[:, :3, 3] - b[:, :3, 3])))
                                   for a, b in zip(poses, b_poses, strict=True))
                        same = "yes" if all(np.array_equal(a, b) for a, b in
                                            zip(poses, b_poses, strict=True)) else "no"
                    elif poses is None and b_poses is None:
                        same = "yes (no poses)"
                    else:
                        same = "no (one has no poses)"
                print(f"| {n} | {t_s:.0f} | {seed} | {r} | {cpu:.2f} | {b_cpu:.2f} | "
                      f"{diff:.2g} | {same} |", flush=True)
    finally:
        here.close()
        if base is not None:
            base.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", default="4,16")
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--every-s", type=float, default=10.0)
    ap.add_argument("--merge-at-s", default="", help="measure one merge at these times")
    ap.add_argument("--baseline-root", type=Path, default=None)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--seeds", default="0", help="synthetic swarm seeds (--merge-at-s)")
    args = ap.parse_args()
    if args.merge_at_s:
        merge_cpu([int(x) for x in args.drones.split(",")],
                  [float(x) for x in args.merge_at_s.split(",")], args.baseline_root, args.runs,
                  [int(x) for x in args.seeds.split(",")])
        return
    print("| drones | flight s | batch merge CPU s | isam2 merge CPU s | stream step CPU ms |")
    print("|---|---|---|---|---|")
    for n in (int(x) for x in args.drones.split(",")):
        for t_s, b, i, s in run(n, args.duration_s, args.every_s):
            print(f"| {n} | {t_s:.0f} | {b:.2f} | {i:.2f} | {1e3 * s:.1f} |", flush=True)


if __name__ == "__main__":
    main()
