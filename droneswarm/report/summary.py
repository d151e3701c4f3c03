"""The end-of-flight summary: how good the shared world model is, and who lied.

Pure numbers in (world build, per-drone inputs, ground truth when the fleet is
simulated), a FlightSummary out; `summary_tables` renders it with rich. Without ground
truth (real vehicles) the error columns are None and not shown.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.table import Table

from droneswarm.fusion import Contribution, FusionConfig, FusionError, Ledger
from droneswarm.world.build import DroneFrame, WorldBuild
from droneswarm.world.records import DroneInputs


@dataclass(frozen=True)
class LandmarkRow:
    tag_id: int
    error_m: float | None  # fused estimate vs truth
    sigma_m: float
    n_accepted: int
    n_rejected: int
    best_single_error_m: float | None  # the best single drone's own estimate vs truth
    best_single_drone: int | None


@dataclass(frozen=True)
class DroneRow:
    sysid: int
    ate_before_m: float | None  # raw odometry, rigidly best-fit to truth
    ate_after_m: float | None  # merged trajectory in the world frame, no re-fit
    accepted: int
    rejected: int
    faulty: bool
    evidence: str
    frame_known: bool


@dataclass(frozen=True)
class SoloRow:
    """One honest drone's own map vs the fused one, over the tags that drone saw."""

    sysid: int
    n_tags: int
    solo_rms_m: float  # its own estimates vs truth
    fused_rms_m: float  # the fused estimates of the same tags vs truth


@dataclass(frozen=True)
class FlightSummary:
    landmarks: tuple[LandmarkRow, ...]
    drones: tuple[DroneRow, ...]
    target_errors_m: Mapping[int, float] = field(default_factory=dict)
    bytes_shared: int = 0
    bytes_raw: int = 0
    solo: tuple[SoloRow, ...] = ()

    @property
    def fused_beats_every_drone(self) -> bool | None:
        """Fused map better (RMS vs truth) than each honest drone's own, on its own tags."""
        if not self.solo:
            return None
        return all(r.fused_rms_m < r.solo_rms_m for r in self.solo)


def umeyama_rigid(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (3, 3), t (3,) minimising |R src + t - dst| over (N, 3) point pairs (no scale)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    H = (src - mu_s).T @ (dst - mu_d)
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ D @ U.T
    return R, mu_d - R @ mu_s


def ate_m(est: np.ndarray, truth: np.ndarray, align: bool) -> float:
    """RMSE between (N, 3) estimated and true positions, optionally after a rigid fit."""
    if len(est) == 0:
        return float("nan")
    if align and len(est) >= 3:
        R, t = umeyama_rigid(est, truth)
        est = est @ R.T + t
    return float(np.sqrt(np.mean(np.sum((est - truth) ** 2, axis=1))))


def solo_tag_estimates(
    inputs: DroneInputs, frame: DroneFrame, fusion_config: FusionConfig
) -> dict[int, np.ndarray]:
    """What one drone alone believes of each tag, in the world frame (its merged frame)."""
    ledger = Ledger(fusion_config)
    for obs in inputs.observations:
        if obs.kind == "tag":
            T = frame.at(obs.time_us)
            R = T[:3, :3]
            mean = R @ obs.position_local_m + T[:3, 3]
            cov = R @ obs.cov_m2 @ R.T
            try:
                ledger.add(Contribution.from_mean_cov(
                    inputs.sysid, obs.seq, obs.time_us, ("tag", obs.object_id), mean, cov))
            except FusionError:
                continue
    out: dict[int, np.ndarray] = {}
    for key, b in ledger.beliefs().items():
        if isinstance(key, tuple):
            out[int(key[1])] = np.asarray(b.mean)
    return out


def summary_tables(s: FlightSummary, has_truth: bool) -> list[Table]:
    lt = Table(title="landmarks (fused)")
    cols = ["tag", "sigma cm", "accepted", "rejected"]
    if has_truth:
        cols[1:1] = ["error cm", "best drone cm"]
    for c in cols:
        lt.add_column(c, justify="right")
    for r in s.landmarks:
        row = [str(r.tag_id), f"{r.sigma_m * 100:.1f}", str(r.n_accepted), str(r.n_rejected)]
        if has_truth:
            err = "-" if r.error_m is None else f"{r.error_m * 100:.1f}"
            best = "-" if r.best_single_error_m is None else (
                f"{r.best_single_error_m * 100:.1f} (#{r.best_single_drone})")
            row[1:1] = [err, best]
        lt.add_row(*row)
    dt = Table(title="drones")
    dcols = ["drone", "frame", "accepted", "rejected", "faulty"]
    if has_truth:
        dcols[2:2] = ["ATE before m", "ATE after m"]
    for c in dcols:
        dt.add_column(c, justify="right" if c != "faulty" else "left")
    for d in s.drones:
        faulty = f"[red]YES: {d.evidence}" if d.faulty else "no"
        row = [str(d.sysid), "known" if d.frame_known else "unaligned", str(d.accepted),
               str(d.rejected), faulty]
        if has_truth:
            b = "-" if d.ate_before_m is None else f"{d.ate_before_m:.2f}"
            a = "-" if d.ate_after_m is None else f"{d.ate_after_m:.2f}"
            row[2:2] = [b, a]
        dt.add_row(*row)
    ot = Table(title="swarm")
    ot.add_column("what")
    ot.add_column("value", justify="right")
    for tid, e in sorted(s.target_errors_m.items()):
        ot.add_row(f"target {tid} track error", f"{e:.2f} m")
    for so in s.solo:
        ot.add_row(f"drone {so.sysid} alone vs fused ({so.n_tags} tags, RMS)",
                   f"{so.solo_rms_m * 100:.1f} vs {so.fused_rms_m * 100:.1f} cm")
    ot.add_row("bytes shared (submaps)", f"{s.bytes_shared:,}")
    ot.add_row("bytes raw (telemetry + detections)", f"{s.bytes_raw:,}")
    if s.bytes_shared:
        ot.add_row("raw / shared", f"{s.bytes_raw / s.bytes_shared:.1f}x")
    beats = s.fused_beats_every_drone
    if beats is not None:
        ot.add_row("fused map beats every honest drone's own", "yes" if beats else "[red]no")
    return [lt, dt, ot]


def solo_estimates(
    build: WorldBuild, inputs: Mapping[int, DroneInputs], fusion_config: FusionConfig
) -> dict[int, dict[int, np.ndarray]]:
    """sysid -> tag id -> (3,) what each honest drone alone believes (its merged frame)."""
    return {
        sysid: solo_tag_estimates(inputs[sysid], frame, fusion_config)
        for sysid, frame in sorted(build.frames.items())
        if not build.world.drones[sysid].faulty
    }


def solo_rows(
    build: WorldBuild, solo: Mapping[int, Mapping[int, np.ndarray]],
    truth_tags_m: Mapping[int, np.ndarray],
) -> tuple[SoloRow, ...]:
    rows = []
    for sysid, est in sorted(solo.items()):
        tags = [t for t in sorted(est) if t in truth_tags_m and t in build.world.landmarks]
        if not tags:
            continue
        own = [float(np.sum((est[t] - truth_tags_m[t]) ** 2)) for t in tags]
        fused = [float(np.sum((build.world.landmarks[t].position_m - truth_tags_m[t]) ** 2))
                 for t in tags]
        rows.append(SoloRow(sysid, len(tags), float(np.sqrt(np.mean(own))),
                            float(np.sqrt(np.mean(fused)))))
    return tuple(rows)


def landmark_rows(
    build: WorldBuild,
    solo: Mapping[int, Mapping[int, np.ndarray]],
    truth_tags_m: Mapping[int, np.ndarray] | None,
) -> tuple[LandmarkRow, ...]:
    rows = []
    for tag_id, lm in sorted(build.world.landmarks.items()):
        err = best = None
        best_drone = None
        if truth_tags_m is not None and tag_id in truth_tags_m:
            truth = np.asarray(truth_tags_m[tag_id])
            err = float(np.linalg.norm(lm.position_m - truth))
            for sysid, est in sorted(solo.items()):
                if tag_id in est:
                    e = float(np.linalg.norm(est[tag_id] - truth))
                    if best is None or e < best:
                        best, best_drone = e, sysid
        rows.append(LandmarkRow(tag_id, err, lm.sigma_m, lm.n_accepted, lm.n_rejected, best,
                                best_drone))
    return tuple(rows)


def summary_json(s: FlightSummary) -> dict[str, object]:
    """The summary as plain JSON-able data (summary.json in the run folder)."""
    import dataclasses

    def plain(v: object) -> object:
        if isinstance(v, float) and not np.isfinite(v):
            return None
        if isinstance(v, np.generic):
            return plain(v.item())
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [plain(x) for x in v]
        return v

    out = plain(dataclasses.asdict(s))
    assert isinstance(out, dict)
    out["fused_beats_every_drone"] = s.fused_beats_every_drone
    return out


def summary_text(s: FlightSummary, has_truth: bool, width: int = 100) -> str:
    """The summary tables as plain text that fits `width` columns (summary.txt, pipes)."""
    import io

    from rich.console import Console

    buf = io.StringIO()
    console = Console(file=buf, width=width, no_color=True, force_terminal=False)
    for table in summary_tables(s, has_truth):
        console.print(table)
    return buf.getvalue()


def write_summary_files(run_dir: Path, s: FlightSummary, has_truth: bool,
                        extra: Mapping[str, object] | None = None) -> tuple[Path, Path]:
    """summary.txt and summary.json in run_dir; extra keys join the JSON (phases, ...)."""
    import json

    txt = run_dir / "summary.txt"
    txt.write_text(summary_text(s, has_truth))
    js = run_dir / "summary.json"
    js.write_text(json.dumps({**summary_json(s), **(extra or {})}, indent=2, default=str))
    return txt, js
