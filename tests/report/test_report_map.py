"""map.png: runs with and without truth, marks the quarantined drone, labels what it draws."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import report_data as rd
from matplotlib.patches import Ellipse

from droneswarm.report.mapplot import _ellipse, map_figure, plot_map
from droneswarm.swarm.swarm import grow_polygon

FIELD = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 60.0], [0.0, 60.0]])
FRAMES = {1: "gps", 2: "gps", 3: "merged", 4: "unaligned"}


def _kw(truth: bool) -> dict[str, object]:
    tracks = rd.tracks()
    rejected = {2: np.random.default_rng(1).normal(size=(40, 3)) * 3 + [30.0, 20.0, 0.0]}
    kw: dict[str, object] = dict(trajectories_m=tracks, frames=FRAMES, field_ne_m=FIELD,
                                 geofence_ne_m=grow_polygon(FIELD, 10.0), rejected_m=rejected)
    if truth:
        w = rd.world()
        kw["truth_tags_m"] = {k: v.position_m + 0.3 for k, v in w.landmarks.items()}
        kw["truth_trajectories_m"] = {k: v + 0.5 for k, v in tracks.items()}
    return kw


def _legend(fig: object) -> list[str]:
    ax = fig.axes[0]  # type: ignore[attr-defined]
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_the_legend_says_what_is_drawn_with_truth() -> None:
    fig = map_figure(rd.world(), **_kw(truth=True))  # type: ignore[arg-type]
    labels = _legend(fig)
    assert "field (survey polygon)" in labels and "geofence" in labels
    assert "drone 1 (GPS)" in labels and "drone 3 (merged)" in labels
    assert "drone 2 (GPS) QUARANTINED" in labels
    assert "drone 4 (unaligned, launch-frame guess)" in labels
    assert "drone 2: 40 excluded detections" in labels
    assert "3-sigma N-E ellipse" in labels and "fused tag: id (1-sigma cm)" in labels
    assert "tag truth" in labels
    assert "quarantined: drone 2" in fig.axes[0].get_title()
    # the rejected detections are crosses, not the tracks' lines
    crosses = [ln for ln in fig.axes[0].get_lines() if ln.get_marker() == "x"]
    assert len(crosses) == 1 and len(crosses[0].get_xdata()) == 40


def test_without_truth_there_is_no_truth_in_the_legend() -> None:
    fig = map_figure(rd.world(faulty=None), **_kw(truth=False))  # type: ignore[arg-type]
    labels = _legend(fig)
    assert not any("truth" in t or "true track" in t for t in labels)
    assert not any("QUARANTINED" in t for t in labels)


def test_the_png_is_a_real_picture(tmp_path: Path) -> None:
    for truth in (True, False):
        path = plot_map(rd.world(), tmp_path / f"map-{truth}.png", **_kw(truth))
        assert path.stat().st_size > 30_000
        img = mpimg.imread(path)
        assert img.shape[0] >= 700 and img.shape[1] >= 1000
        ink = np.mean(np.any(img[..., :3] < 0.9, axis=-1))
        assert 0.03 < ink < 0.6, ink  # drawn on, and not a filled blob
        crimson = np.all(np.abs(img[..., :3] - [0.863, 0.078, 0.235]) < 0.06, axis=-1)
        assert crimson.sum() > 50  # the tags and their ellipses


def test_without_frames_only_the_unaligned_drone_is_labelled() -> None:
    fig = map_figure(rd.world(faulty=None), trajectories_m=rd.tracks())
    labels = _legend(fig)
    assert "drone 1" in labels and "drone 3" in labels
    assert "drone 4 (unaligned, launch-frame guess)" in labels


def test_an_empty_world_still_draws() -> None:
    fig = map_figure(rd.world(faulty=None, n_drones=0))
    assert fig.axes[0].get_title().startswith("droneswarm map")


def test_the_ellipse_is_n_sigma_of_the_north_east_covariance() -> None:
    # north variance 4 m^2, east 1 m^2: 3-sigma semi-axes 6 m (north) and 3 m (east)
    e = _ellipse(np.array([10.0, 20.0]), np.diag([4.0, 1.0]), 3.0)
    assert isinstance(e, Ellipse)
    assert e.center == (20.0, 10.0)  # plotted as (east, north)
    assert np.isclose(e.width, 12.0) and np.isclose(e.height, 6.0)
    assert np.isclose(e.angle % 180.0, 90.0)  # the major axis points north
