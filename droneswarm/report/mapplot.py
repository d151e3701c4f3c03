"""The map picture: fused tags with 3-sigma covariance ellipses, drone tracks, ground truth.

Plotted in the world frame's north-east plane (x axis east, y axis north, metres), so
it reads like a map. Uses matplotlib's Agg backend: no display needed.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from droneswarm.world import WorldModel  # noqa: E402


def _ellipse(mean_ne: np.ndarray, cov_ne: np.ndarray, n_sigma: float, **kw: object) -> Ellipse:
    """Ellipse patch (in east-north axes) of an N-E covariance (2, 2)."""
    vals, vecs = np.linalg.eigh(cov_ne)
    vals = np.clip(vals, 0.0, None)
    major = vecs[:, 1]
    angle_deg = float(np.degrees(np.arctan2(major[0], major[1])))  # from east axis
    w = 2 * n_sigma * float(np.sqrt(vals[1]))
    h = 2 * n_sigma * float(np.sqrt(vals[0]))
    return Ellipse((float(mean_ne[1]), float(mean_ne[0])), w, h, angle=angle_deg, **kw)  # type: ignore[arg-type]


def plot_map(
    world: WorldModel,
    path: Path,
    *,
    trajectories_m: Mapping[int, np.ndarray] | None = None,
    truth_tags_m: Mapping[int, np.ndarray] | None = None,
    truth_trajectories_m: Mapping[int, np.ndarray] | None = None,
    n_sigma: float = 3.0,
    title: str = "droneswarm map",
) -> Path:
    """Write a PNG to `path`. trajectories: sysid -> (N, 3) world NED positions."""
    fig, ax = plt.subplots(figsize=(9, 8), dpi=110)
    colors = plt.get_cmap("tab10")
    for i, (sysid, traj) in enumerate(sorted((trajectories_m or {}).items())):
        if len(traj):
            ax.plot(traj[:, 1], traj[:, 0], "-", lw=1.2, color=colors(i % 10),
                    label=f"drone {sysid}")
    for i, (sysid, traj) in enumerate(sorted((truth_trajectories_m or {}).items())):
        if len(traj):
            ax.plot(traj[:, 1], traj[:, 0], ":", lw=0.8, color=colors(i % 10), alpha=0.7,
                    label=f"drone {sysid} truth")
    if truth_tags_m:
        pts = np.array([truth_tags_m[k] for k in sorted(truth_tags_m)])
        ax.plot(pts[:, 1], pts[:, 0], "k+", ms=10, label="tag truth")
    for tag_id, lm in sorted(world.landmarks.items()):
        ax.add_patch(_ellipse(lm.position_m[:2], lm.cov_m2[:2, :2], n_sigma, fill=False,
                              color="crimson", lw=1.0))
        ax.plot(lm.position_m[1], lm.position_m[0], "o", color="crimson", ms=3)
        ax.annotate(f"{tag_id} ({lm.sigma_m * 100:.0f} cm)", (lm.position_m[1], lm.position_m[0]),
                    textcoords="offset points", xytext=(4, 4), fontsize=7)
    for tid, tg in sorted(world.targets.items()):
        ax.plot(tg.position_m[1], tg.position_m[0], "s", color="darkorange", ms=6)
        ax.annotate(f"target {tid}", (tg.position_m[1], tg.position_m[0]),
                    textcoords="offset points", xytext=(4, -10), fontsize=7)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    ax.set_title(f"{title} (ellipses: {n_sigma:g} sigma)")
    ax.legend(fontsize=7, loc="best")
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
