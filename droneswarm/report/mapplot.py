"""The map picture (map.png): the field, the fused tags, drone tracks, quarantined drones.

Plotted in the world frame's north-east plane (x axis east, y axis north, metres), so it
reads like a map. What is drawn, and labelled so in the legend and the footnote:

- the field (the survey polygon) and the geofence the missions were checked against;
- each fused tag with the n_sigma ellipse of its north-east covariance (3 by default:
  98.9 % of a 2-D Gaussian), labelled "id (sigma cm)" with the same 1-sigma RMS of
  x, y, z as the summary tables;
- each drone's trajectory, labelled with how its frame was fixed (GPS, merged by the
  map merge, or unaligned: shown in its launch frame, a guess); dotted, its true track
  when the fleet is simulated;
- a quarantined drone marked QUARANTINED in the legend, and the tag detections the
  ledger excluded drawn as crosses in its colour.

Uses matplotlib's Agg backend: no display needed.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from droneswarm.world import WorldModel  # noqa: E402

_FRAME_LABEL = {"gps": "GPS", "merged": "merged", "unaligned": "unaligned, launch-frame guess"}
_TAG = "crimson"
# drone colours: tab10 without its red (the tags') and grey (the geofence's)
_DRONE_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:pink",
                 "tab:olive", "tab:cyan", "navy", "teal")


def _ellipse(mean_ne: np.ndarray, cov_ne: np.ndarray, n_sigma: float, **kw: object) -> Ellipse:
    """Ellipse patch (in east-north axes) of an N-E covariance (2, 2)."""
    vals, vecs = np.linalg.eigh(cov_ne)
    vals = np.clip(vals, 0.0, None)
    major = vecs[:, 1]  # (north, east) components
    angle_deg = float(np.degrees(np.arctan2(major[0], major[1])))  # from the east axis
    w = 2 * n_sigma * float(np.sqrt(vals[1]))
    h = 2 * n_sigma * float(np.sqrt(vals[0]))
    return Ellipse((float(mean_ne[1]), float(mean_ne[0])), w, h, angle=angle_deg, **kw)  # type: ignore[arg-type]


def _closed(poly_ne: np.ndarray) -> np.ndarray:
    p = np.asarray(poly_ne, dtype=float).reshape(-1, 2)
    return np.vstack([p, p[:1]])


def _area(ax: Axes, field_ne_m: np.ndarray | None, geofence_ne_m: np.ndarray | None) -> None:
    if geofence_ne_m is not None and len(geofence_ne_m) >= 3:
        g = _closed(geofence_ne_m)
        ax.plot(g[:, 1], g[:, 0], "--", color="dimgray", lw=1.0, label="geofence")
    if field_ne_m is not None and len(field_ne_m) >= 3:
        f = _closed(field_ne_m)
        ax.fill(f[:, 1], f[:, 0], color="0.5", alpha=0.08, lw=0)
        ax.plot(f[:, 1], f[:, 0], "-", color="black", lw=1.4,
                label="field (survey polygon)")


def _drones(ax: Axes, world: WorldModel, tracks: Mapping[int, np.ndarray],
            truth: Mapping[int, np.ndarray], frames: Mapping[int, str],
            rejected: Mapping[int, np.ndarray]) -> None:
    sysids = sorted(set(tracks) | set(truth) | set(rejected) | set(world.drones))
    for i, sysid in enumerate(sysids):
        c = _DRONE_COLORS[i % len(_DRONE_COLORS)]
        d = world.drones.get(sysid)
        # without `frames` only "unaligned" is known from the world model
        kind = frames.get(sysid, "" if d is None or d.frame_known else "unaligned")
        label = f"drone {sysid}" + (f" ({_FRAME_LABEL.get(kind, kind)})" if kind else "")
        faulty = d is not None and d.faulty
        if faulty:
            label += " QUARANTINED"
        tr = tracks.get(sysid)
        if tr is not None and len(tr):
            ax.plot(tr[:, 1], tr[:, 0], "-" if kind != "unaligned" else "-.",
                    lw=2.2 if faulty else 1.3, color=c, label=label)
        else:
            ax.plot([], [], "-", color=c, label=label + ", no track")
        tt = truth.get(sysid)
        if tt is not None and len(tt):
            ax.plot(tt[:, 1], tt[:, 0], ":", lw=0.8, color=c, alpha=0.8)
        rj = rejected.get(sysid)
        if rj is not None and len(rj):
            ax.plot(rj[:, 1], rj[:, 0], "x", color=c, ms=5, mew=1.2, alpha=0.8,
                    label=f"drone {sysid}: {len(rj)} excluded detections")


def _tags(ax: Axes, world: WorldModel, truth_tags_m: Mapping[int, np.ndarray] | None,
          n_sigma: float) -> None:
    if truth_tags_m:
        pts = np.array([truth_tags_m[k] for k in sorted(truth_tags_m)])
        ax.plot(pts[:, 1], pts[:, 0], "k+", ms=11, mew=1.2, label="tag truth")
    for tag_id, lm in sorted(world.landmarks.items()):
        ax.add_patch(_ellipse(lm.position_m[:2], lm.cov_m2[:2, :2], n_sigma, fill=False,
                              color=_TAG, lw=1.0))
        ax.plot(lm.position_m[1], lm.position_m[0], "o", color=_TAG, ms=3.5)
        ax.annotate(f"{tag_id} ({lm.sigma_m * 100:.0f} cm)",
                    (lm.position_m[1], lm.position_m[0]), textcoords="offset points",
                    xytext=(5, 4), fontsize=8,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                          "alpha": 0.7})
    if world.landmarks:
        ax.plot([], [], "o", color=_TAG, ms=3.5, label="fused tag: id (1-sigma cm)")
        ax.add_line(Line2D([], [], color=_TAG, lw=1.0,
                           label=f"{n_sigma:g}-sigma N-E ellipse"))
    for tid, tg in sorted(world.targets.items()):
        ax.plot(tg.position_m[1], tg.position_m[0], "D", color="black", mfc="gold", ms=7)
        ax.annotate(f"target {tid}", (tg.position_m[1], tg.position_m[0]),
                    textcoords="offset points", xytext=(5, -11), fontsize=8)


def map_figure(
    world: WorldModel,
    *,
    trajectories_m: Mapping[int, np.ndarray] | None = None,
    truth_tags_m: Mapping[int, np.ndarray] | None = None,
    truth_trajectories_m: Mapping[int, np.ndarray] | None = None,
    frames: Mapping[int, str] | None = None,
    field_ne_m: np.ndarray | None = None,
    geofence_ne_m: np.ndarray | None = None,
    rejected_m: Mapping[int, np.ndarray] | None = None,
    n_sigma: float = 3.0,
    title: str = "droneswarm map",
) -> Figure:
    """The map as a matplotlib Figure (see the module docstring); close it when done.

    trajectories_m, truth_trajectories_m, rejected_m: sysid -> (N, 3) world NED positions;
    frames: sysid -> "gps" | "merged" | "unaligned"; field_ne_m, geofence_ne_m: (K, 2)
    north-east polygons in metres.
    """
    fig, ax = plt.subplots(figsize=(12, 8.5), dpi=100)
    _area(ax, field_ne_m, geofence_ne_m)
    _drones(ax, world, trajectories_m or {}, truth_trajectories_m or {}, frames or {},
            rejected_m or {})
    _tags(ax, world, truth_tags_m, n_sigma)
    if truth_trajectories_m:
        ax.plot([], [], ":", color="gray", lw=0.8, label="true track (dotted, drone colour)")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    quarantined = world.faulty_drones
    ax.set_title(f"{title}: world v{world.version}, {len(world.landmarks)} tags"
                 + (f", quarantined: drone {', '.join(map(str, quarantined))}"
                    if quarantined else ""))
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.text(0.01, 0.01, f"Ellipses: {n_sigma:g}-sigma of each tag's north-east covariance. "
             "Labels: tag id (1-sigma RMS of x, y, z, as in summary.txt).", fontsize=8,
             color="dimgray")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return fig


def plot_map(world: WorldModel, path: Path, **kw: Any) -> Path:
    """Write the map PNG to `path` and return the path; keywords as for map_figure."""
    fig = map_figure(world, **kw)
    try:
        path = Path(path)
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path
