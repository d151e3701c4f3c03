"""Runs another checkout's MapMerger for bench/posegraph.py (the baseline, in the same run).

    python bench/merge_worker.py CODE_ROOT   # CODE_ROOT holds that version's droneswarm/

Reads pickled requests from stdin, one after another: (list of Submap field dicts, the
MappingConfig keyword arguments[, GPS frame priors: (sysid, world_from_local (4, 4),
sigma_m, sigma_rad, every_keyframe) tuples, as `build.merge_submaps` takes them]);
writes a pickled reply for each: keyframe poses per drone (or None when the merge
returned none), the rejected closure ids, converged, and the merge's wall time and CPU
time (process_time: all threads). Both sides speak plain numpy, so the two versions
never meet. `MergeWorker` is the client (bench/posegraph.py's baseline, bench/stream_merge.py).
"""

from __future__ import annotations

import dataclasses
import pickle
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve()

Reply = tuple[list | None, set, bool, float, float]  # type: ignore[type-arg]


class MergeWorker:
    """This script over the checkout `root`, in its own process: one merge per request."""

    def __init__(self, root: Path) -> None:
        if not (root / "droneswarm" / "mapping").is_dir():
            raise SystemExit(f"--baseline-root {root}: no droneswarm/mapping there")
        self.proc = subprocess.Popen([sys.executable, str(HERE), str(root)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     cwd=str(root))

    def merge(self, submaps: Sequence[Any], config: dict[str, Any],
              priors: Sequence[tuple] = ()) -> Reply:  # type: ignore[type-arg]
        """(poses per drone or None, rejected closure ids, converged, wall s, CPU s) of
        the merge of submaps (Submap objects) with config (MappingConfig keyword arguments)
        and GPS frame priors."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        fs = [{f.name: getattr(s, f.name) for f in dataclasses.fields(s)} for s in submaps]
        pickle.dump((fs, config, list(priors)), self.proc.stdin)
        self.proc.stdin.flush()
        out: Reply = pickle.load(self.proc.stdout)
        return out

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        self.proc.wait(timeout=600)


def main() -> int:
    sys.path.insert(0, sys.argv[1])
    from droneswarm.mapping import MapMerger, MappingConfig, Submap

    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            request = pickle.load(stdin)
        except EOFError:
            return 0
        fields, config = request[0], request[1]
        priors = request[2] if len(request) > 2 else ()
        t0, c0 = time.perf_counter(), time.process_time()
        m = MapMerger(MappingConfig(**config))
        for sysid, T, sigma_m, sigma_rad, every in priors:
            m.set_frame_prior(sysid, T, sigma_m, sigma_rad, every)
        for f in fields:
            m.add_submap(Submap(**f))
        res = m.optimize(incremental=False)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        poses = (None if len(res.keyframe_poses_world) < len(fields)
                 else [res.keyframe_poses_world[f["drone_id"]] for f in fields])
        rejected = {("closure", c.drone_id, c.item) for c in res.constraints
                    if c.kind == "closure" and c.status == "rejected"}
        pickle.dump((poses, rejected, bool(res.converged), dt, cpu), stdout)
        stdout.flush()


if __name__ == "__main__":
    raise SystemExit(main())
