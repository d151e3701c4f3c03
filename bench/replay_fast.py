"""`droneswarm replay --fast` of a recorded flight: from its /swarm/inputs and from its frames.

    .venv/bin/python bench/replay_fast.py                       # logs/latest/flight.mcap
    .venv/bin/python bench/replay_fast.py LOG.mcap --runs 3

Each run is a fresh `droneswarm replay` process (what a user waits for), interleaved:
`--fast` (every version rebuilt from the recorded events and merges) and `--fast
--frames` (the same, with the frames parsed again: the path every replay took before the
log carried its inputs). Printed per run: the whole replay as the CLI reports it (from
the supervisor's start to the final build: every version rebuilt and compared) and its
speed-up, the process's wall time (imports and reading the log included) and whether
every version and the final model came out bit for bit. Exits 1 if a run did not
reproduce the recording. The new logs go to a temporary folder.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_WHOLE = re.compile(r"whole replay \(every version and the final build\): ([\d.]+) s, "
                    r"([\d.]+)x real time")
_FLIGHT = re.compile(r"([\d.]+) s of flight")


def _run(log: Path, out_dir: Path, frames: bool) -> tuple[float, float, float, float, bool]:
    """(flight s, whole replay s, speed-up, process s, reproduced)."""
    cmd = [sys.executable, "-m", "droneswarm.cli", "replay", str(log), "--fast",
           "--logs", str(out_dir)] + (["--frames"] if frames else [])
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, check=False)
    process_s = time.perf_counter() - t0
    whole, flight = _WHOLE.search(res.stdout), _FLIGHT.search(res.stdout)
    if whole is None or flight is None:
        raise SystemExit(f"replay failed (exit {res.returncode}):\n{res.stdout}\n{res.stderr}")
    ok = (res.returncode == 0 and "every world version reproduced bit for bit" in res.stdout
          and "final world model bit-identical" in res.stdout)
    if frames == ("from /swarm/inputs" in res.stdout):
        raise SystemExit(f"the replay did not take the path asked for:\n{res.stdout}")
    return (float(flight.group(1)), float(whole.group(1)), float(whole.group(2)), process_s,
            ok)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", type=Path, nargs="?", default=Path("logs/latest/flight.mcap"))
    ap.add_argument("--runs", type=int, default=3, help="runs of each path (interleaved)")
    args = ap.parse_args()
    if not args.log.exists():
        raise SystemExit(f"{args.log}: no such log (run `make demo` first)")
    rows: list[tuple[str, tuple[float, float, float, float, bool]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            for frames in (False, True):
                name = "--fast --frames" if frames else "--fast (inputs)"
                got = _run(args.log, Path(tmp), frames)
                rows.append((name, got))
                print(f"run {i + 1} {name:16s} whole {got[1]:5.2f} s ({got[2]:5.1f}x)  "
                      f"process {got[3]:5.2f} s ({got[0] / got[3]:4.1f}x)  "
                      f"bit for bit: {'yes' if got[4] else 'NO'}", flush=True)
    print(f"\n{args.log}: {rows[0][1][0]:.1f} s of flight")
    print(f"{'path':16s} {'whole replay s':>16s} {'speed-up':>12s} {'process s':>12s}")
    for name in ("--fast (inputs)", "--fast --frames"):
        got = [g for n, g in rows if n == name]
        print(f"{name:16s} {min(g[1] for g in got):7.2f}-{max(g[1] for g in got):<7.2f} "
              f"{min(g[2] for g in got):5.1f}-{max(g[2] for g in got):<5.1f}x "
              f"{min(g[3] for g in got):5.2f}-{max(g[3] for g in got):<5.2f}")
    return 0 if all(g[4] for _, g in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
