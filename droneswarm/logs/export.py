"""Export a flight log for other tools: trajectories in TUM format, landmarks as CSV.

TUM (what evo reads, `evo_ape tum truth.tum estimate.tum`): one line per pose,
`timestamp tx ty tz qx qy qz qw`, timestamp in seconds of log time (receipt time, the
same clock for every file, so evo can associate them), after one `#` comment line. Per
drone, from its channels:

- `drone<N>.tum`: the poses as recorded (`/drone/<N>/pose`, in the drone's local frame);
- `drone<N>_world.tum`: the same poses in the world frame, through the latest
  `world -> drone<N>_local` transform (`/drone/<N>/tf`, from the merge or the import) at
  or before each pose (poses before the first transform are left out and counted);
- `drone<N>_truth.tum`: the simulator's true poses (`/drone/<N>/truth`), when the log has
  them: compare it with `drone<N>_world.tum`.

A damaged log is exported as far as it can be read, and the report says so
(`ExportReport.warnings`). Landmarks: the last world model's, one row each with
position, covariance and counts.
"""

from __future__ import annotations

import bisect
import csv
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from droneswarm.logs.errors import LogError
from droneswarm.logs.reader import FlightLog, LogMessage

_DRONE_TOPIC = re.compile(r"^/drone/(\d+)/(pose|tf|truth)$")


@dataclass
class ExportReport:
    files: dict[str, Path]  # what -> path
    rows: dict[str, int]
    warnings: list[str] = field(default_factory=list)
    left_out: dict[str, int] = field(default_factory=dict)  # what -> poses not exported

    def __str__(self) -> str:
        lines = [f"warning: {w}" for w in self.warnings]
        for what, p in self.files.items():
            extra = f" ({self.left_out[what]} left out)" if self.left_out.get(what) else ""
            lines.append(f"{what}: {self.rows[what]} rows{extra} -> {p}")
        if not self.files:
            lines.append("trajectories: none (the log has no /drone/<N>/pose channel)")
        return "\n".join(lines)


def _stamp(log_time_ns: int) -> str:
    return f"{log_time_ns // 1_000_000_000}.{log_time_ns % 1_000_000_000:09d}"


def _pose(log: FlightLog, msg: LogMessage) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion xyzw (4,)) of a PoseInFrame message."""
    try:
        p, q = msg.decoded["pose"]["position"], msg.decoded["pose"]["orientation"]
        return (np.array([p["x"], p["y"], p["z"]], dtype=float),
                np.array([q["x"], q["y"], q["z"], q["w"]], dtype=float))
    except (KeyError, TypeError, ValueError) as e:
        raise LogError(log.path, f"bad pose message on {msg.topic} at {msg.time_us} us: "
                       f"{e!r}") from e


def _transform(log: FlightLog, msg: LogMessage) -> np.ndarray:
    """(4, 4) parent_from_child of a FrameTransform message."""
    try:
        t, q = msg.decoded["translation"], msg.decoded["rotation"]
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat([q["x"], q["y"], q["z"], q["w"]]).as_matrix()
        T[:3, 3] = [t["x"], t["y"], t["z"]]
        return T
    except (KeyError, TypeError, ValueError) as e:
        raise LogError(log.path, f"bad transform on {msg.topic} at {msg.time_us} us: "
                       f"{e!r}") from e


def _line(t_ns: int, p: np.ndarray, q: np.ndarray) -> str:
    return f"{_stamp(t_ns)} " + " ".join(repr(float(v)) for v in (*p, *q))


def export_tum(log: FlightLog, out_dir: Path) -> ExportReport:
    """Write the TUM files of the module doc into out_dir (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    topics = {c.topic: (int(m.group(1)), m.group(2)) for c in log.channels()
              if (m := _DRONE_TOPIC.match(c.topic))}
    poses: dict[int, list[tuple[int, np.ndarray, np.ndarray, str]]] = {}
    tfs: dict[int, tuple[list[int], list[np.ndarray]]] = {}
    truth: dict[int, list[str]] = {}
    for msg in log.messages(list(topics)):
        sysid, what = topics[msg.topic]
        if what == "pose":
            p, q = _pose(log, msg)
            frame = str(msg.decoded.get("frame_id", ""))
            poses.setdefault(sysid, []).append((msg.log_time_ns, p, q, frame))
        elif what == "tf":
            times, mats = tfs.setdefault(sysid, ([], []))
            times.append(msg.log_time_ns)
            mats.append(_transform(log, msg))
        else:
            p, q = _pose(log, msg)
            truth.setdefault(sysid, []).append(_line(msg.log_time_ns, p, q))
    rep = ExportReport({}, {})
    problems = log.verify()
    if problems:
        rep.warnings.append(f"{log.path} is damaged ({len(problems)} problems, first: "
                            f"{problems[0]}); exported what could be read")
    for sysid, rows in sorted(poses.items()):
        frame = rows[0][3] if rows else ""
        _write(rep, out_dir, f"drone{sysid}", f"drone {sysid} poses in frame {frame}",
               [_line(t, p, q) for t, p, q, _ in rows])
        world_rows, left = _to_world(rows, tfs.get(sysid))
        if world_rows or sysid in tfs:
            _write(rep, out_dir, f"drone{sysid}_world",
                   f"drone {sysid} poses in frame world (through /drone/{sysid}/tf)",
                   world_rows)
            rep.left_out[f"drone{sysid}_world"] = left
    for sysid, lines in sorted(truth.items()):
        _write(rep, out_dir, f"drone{sysid}_truth",
               f"drone {sysid} true poses in frame world (simulator)", lines)
    return rep


def _to_world(rows: list[tuple[int, np.ndarray, np.ndarray, str]],
              tf: tuple[list[int], list[np.ndarray]] | None) -> tuple[list[str], int]:
    """World-frame lines of the poses, and how many had no transform yet."""
    out, left = [], 0
    for t, p, q, frame in rows:
        if frame == "world":
            out.append(_line(t, p, q))
            continue
        i = 0 if tf is None else bisect.bisect_right(tf[0], t)
        if tf is None or i == 0:
            left += 1
            continue
        T = tf[1][i - 1]
        pw = T[:3, :3] @ p + T[:3, 3]
        qw = (Rotation.from_matrix(T[:3, :3]) * Rotation.from_quat(q)).as_quat()
        out.append(_line(t, pw, qw))
    return out, left


def _write(rep: ExportReport, out_dir: Path, what: str, header: str, lines: list[str]) -> None:
    path = out_dir / f"{what}.tum"
    path.write_text(f"# droneswarm {header}\n" + "".join(x + "\n" for x in lines))
    rep.files[what], rep.rows[what] = path, len(lines)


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
