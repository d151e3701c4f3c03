"""Build cost per world version over the flight: minute 1 against minute 2.

A synthetic swarm (tests/world_synth.py: GPS and GPS-denied drones, six tags, one target,
10 Hz odometry, seeded) is fed to DroneRecords and a WorldStream is stepped every
`--version-s` of flight, as the supervisor does: a background batch merge (GTSAM solves
in their own process) started at most every `--merge-s` and adopted by the first version
after it finished. `--wait-merge`: the version at the next merge point waits for it, so
the run is deterministic whatever the load; `--sync-at-s T`: an on-demand version, merged
at once, at T, and the --wait-merge merges every --merge-s after it (a big fleet's live
run gets few merges in two minutes: 3 at 64 drones in bench/e2e.py).

The figure is the CPU time of this thread per version (`WorldStream.step`: the new
contributions, the version's read-out); the merges run in their own thread and process
and are not in it. Printed per fleet size: the median, p90 and mean over the versions of
the first and of the second half of the flight, and the ratio of the medians (the
target: minute 2 within 1.2x of minute 1).

    nice -n 10 .venv/bin/python bench/stream_build.py --drones 16,64 --duration-s 120 \
        --wait-merge --sync-at-s 10 --merge-s 50
    ... --profile 64   # cProfile of the steps of each half, for that fleet size
    ... --advance-s 1  # each merge folded by the merge thread 1 s before its adoption

`--advance-s S` (with --wait-merge): the merge thread folds each merge up to the version
S seconds before the one that adopts it (`WorldStream.step(advance=True)`, what the
supervisor does with the first version after a merge finishes), so the adopting
version folds only those S seconds; 0 is the adopting version folding everything since
the merge's cut.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from droneswarm.mapping import MappingConfig  # noqa: E402
from droneswarm.world.build import BuildSettings  # noqa: E402
from droneswarm.world.records import DroneRecord  # noqa: E402
from droneswarm.world.stream import WorldStream  # noqa: E402
from tests.world_synth import ORIGIN, PERIOD_US, fleet_events  # noqa: E402


@dataclass
class Run:
    """CPU ms per version of each half of the flight, and the profiles (when asked)."""

    cpu_ms: tuple[list[float], list[float]]
    profiles: tuple[cProfile.Profile, cProfile.Profile] | None
    versions: int
    merges: int
    adopted: int
    adopt_ms: list[float]  # CPU ms of each version that adopted a merge (its catch-up)


def run(n: int, duration_s: float, seed: int, version_s: float, merge_s: float,
        profile: bool, wait_merge: bool, sync_at_s: float, advance_s: float = 0.0) -> Run:
    ticks = int(duration_s * 1e6 / PERIOD_US)
    events = fleet_events(ticks, seed, n)
    records = {s: DroneRecord(s, MappingConfig(), ORIGIN) for s in events}
    pos = dict.fromkeys(events, 0)
    vt = max(1, int(version_s * 1e6 / PERIOD_US))
    mt = max(vt, int(merge_s * 1e6 / PERIOD_US))
    st = int(sync_at_s * 1e6 / PERIOD_US) // vt * vt  # the on-demand version's tick
    at = int(advance_s * 1e6 / PERIOD_US) // vt * vt  # ticks from an advance to its adoption
    if at >= mt:
        raise SystemExit(f"--advance-s {advance_s} must be under --merge-s {merge_s}")
    cpu: tuple[list[float], list[float]] = ([], [])
    adopt_ms: list[float] = []
    profs = (cProfile.Profile(), cProfile.Profile()) if profile else None
    version = 0
    last_merge: int | None = None
    with WorldStream(ORIGIN, BuildSettings(), merge_process=True) as stream:
        for t in range(vt, ticks + 1, vt):
            for s, evs in events.items():  # every drone's events before the cut
                while pos[s] < len(evs) and evs[pos[s]].time_us < t * PERIOD_US:
                    records[s].on_event(evs[pos[s]])
                    pos[s] += 1
            inputs = {s: r.inputs() for s, r in sorted(records.items())}
            version += 1
            sync = t == st
            advance = False
            if sync:  # an on-demand version: merged at once, the first epoch
                adopt = start = False
                last_merge = t
            elif wait_merge:
                due = t > st and (t - st) % mt == 0
                adopt = stream.merge_pending and due  # waits for it: deterministic
                start = due
                # advance_s before the adoption, the merge thread folds it up to here
                advance = (at > 0 and stream.merge_pending and not stream.merge_advanced
                           and t > st and (t - st) % mt == mt - at)
            else:  # as the supervisor decides
                adopt = stream.merge_done and (stream.merge_advanced or at == 0)
                advance = at > 0 and stream.merge_done and not stream.merge_advanced
                due = last_merge is None or t - last_merge >= mt
                start = due and (adopt or not stream.merge_pending)
            if start and not sync:
                last_merge = t
            half = 0 if 2 * t < ticks else 1
            p = profs[half] if profs is not None else None
            c0 = time.thread_time()
            if p is not None:
                p.enable()
            stream.step(inputs, version=version, adopt=adopt, start_merge=start,
                        sync_merge=sync, advance=advance)
            if p is not None:
                p.disable()
            cpu[half].append(1e3 * (time.thread_time() - c0))
            if adopt:
                adopt_ms.append(cpu[half][-1])
        merges, adopted = stream.stats.merges_started, stream.stats.epochs_adopted
    return Run(cpu, profs, version, merges, adopted, adopt_ms)


def p90(xs: list[float]) -> float:
    return statistics.quantiles(xs, n=10)[-1] if len(xs) > 1 else xs[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", default="16,64")
    ap.add_argument("--duration-s", type=float, default=120.0)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--version-s", type=float, default=0.2)
    ap.add_argument("--merge-s", type=float, default=2.0)
    ap.add_argument("--profile", type=int, default=0, help="profile this fleet size")
    ap.add_argument("--wait-merge", action="store_true", help="deterministic merge cadence")
    ap.add_argument("--sync-at-s", type=float, default=-1.0,
                    help="an on-demand version (merged at once) at this flight time")
    ap.add_argument("--advance-s", type=float, default=0.0,
                    help="with --wait-merge: the merge thread folds each merge up to the "
                         "version this long before its adoption (0: the adopting version "
                         "folds everything since the merge's cut); without it: advance "
                         "each finished merge first, as the supervisor does")
    ap.add_argument("--label", default="", help="a name for this code in the table")
    args = ap.parse_args()
    print("| code | drones | seed | versions | CPU ms / version median, 1st / 2nd half (ratio)"
          " | p90 1st / 2nd half | mean 1st / 2nd half | epochs adopted | adopting versions"
          " ms | max ms |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in (int(x) for x in args.drones.split(",")):
        for seed in (int(x) for x in args.seeds.split(",")):
            r = run(n, args.duration_s, seed, args.version_s, args.merge_s,
                    args.profile == n, args.wait_merge, args.sync_at_s, args.advance_s)
            a, b = r.cpu_ms
            m1, m2 = statistics.median(a), statistics.median(b)
            print(f"| {args.label} | {n} | {seed} | {r.versions} | {m1:.2f} / {m2:.2f} "
                  f"({m2 / m1:.2f}) | {p90(a):.2f} / {p90(b):.2f} | "
                  f"{statistics.mean(a):.2f} / {statistics.mean(b):.2f} | {r.adopted} | "
                  f"{', '.join(f'{x:.0f}' for x in r.adopt_ms) or '-'} | {max(a + b):.0f} |",
                  flush=True)
            if r.profiles is not None:
                for i, prof in enumerate(r.profiles):
                    print(f"---- profile, half {i + 1}")
                    pstats.Stats(prof).sort_stats("tottime").print_stats(25)


if __name__ == "__main__":
    main()
