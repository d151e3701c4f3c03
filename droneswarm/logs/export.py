"""Export a flight log for other tools: per-drone trajectories in TUM format, landmarks as CSV.

TUM (what evo reads): one line per pose, `timestamp tx ty tz qx qy qz qw`, timestamp in
seconds, from a drone's `/drone/<sysid>/pose` channel (positions in the pose's frame, as
recorded; the frame is named in the file's first comment line). Landmarks: the last
world model's landmarks, one row each with position, covariance and counts.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from droneswarm.logs.errors import LogError
from droneswarm.logs.reader import FlightLog

_POSE_TOPIC = re.compile(r"^/drone/(\d+)/pose$")


@dataclass
class ExportReport:
    files: dict[str, Path]  # what -> path
    rows: dict[str, int]

    def __str__(self) -> str:
        return "\n".join(f"{what}: {self.rows[what]} rows -> {p}" for what, p in self.files.items())


def export_tum(log: FlightLog, out_dir: Path) -> ExportReport:
    """Write `drone<sysid>.tum` per drone with a pose channel into out_dir (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    topics = {c.topic: int(m.group(1)) for c in log.channels()
              if (m := _POSE_TOPIC.match(c.topic))}
    lines: dict[int, list[str]] = {s: [] for s in topics.values()}
    frames: dict[int, str] = {}
    for msg in log.messages(list(topics)):
        sysid = topics[msg.topic]
        d = msg.decoded
        try:
            ts = d["timestamp"]
            p, q = d["pose"]["position"], d["pose"]["orientation"]
            stamp_s = f"{int(ts['sec'])}.{int(ts['nsec']):09d}"  # exact, no float rounding
            lines[sysid].append(f"{stamp_s} {p['x']!r} {p['y']!r} {p['z']!r} "
                                f"{q['x']!r} {q['y']!r} {q['z']!r} {q['w']!r}")
            frames.setdefault(sysid, str(d.get("frame_id", "")))
        except (KeyError, TypeError, ValueError) as e:
            raise LogError(log.path, f"bad pose message on {msg.topic} at {msg.time_us} us: "
                           f"{e!r}") from e
    files, rows = {}, {}
    for sysid, ls in sorted(lines.items()):
        path = out_dir / f"drone{sysid}.tum"
        header = f"# droneswarm drone {sysid} poses in frame {frames.get(sysid, '')}\n"
        path.write_text(header + "".join(x + "\n" for x in ls))
        files[f"drone{sysid}"], rows[f"drone{sysid}"] = path, len(ls)
    return ExportReport(files, rows)


LANDMARK_COLUMNS = ["tag_id", "x_m", "y_m", "z_m", "sigma_m", "cov_xx", "cov_xy", "cov_xz",
                    "cov_yy", "cov_yz", "cov_zz", "n_accepted", "n_rejected", "rule",
                    "conflict", "time_us"]


def export_landmarks_csv(log: FlightLog, out: Path, time_us: int | None = None) -> ExportReport:
    """The landmarks of the world model at time_us (default: the last one) as CSV."""
    world = log.world_at_us(time_us if time_us is not None else 2**63 - 1)
    if world is None:
        raise LogError(log.path, "no world model recorded (channel /swarm/world is empty)")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(LANDMARK_COLUMNS)
        for tag_id in sorted(world.landmarks):
            lm = world.landmarks[tag_id]
            c = np.asarray(lm.cov_m2)
            w.writerow([tag_id, *(repr(float(v)) for v in lm.position_m), repr(lm.sigma_m),
                        *(repr(float(c[i, j])) for i, j in
                          ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))),
                        lm.n_accepted, lm.n_rejected, lm.rule, int(lm.conflict),
                        world.time_us])
    return ExportReport({"landmarks": out}, {"landmarks": len(world.landmarks)})
