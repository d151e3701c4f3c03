"""WorldModel snapshots are immutable and survive a trip to a worker process (pickle)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from droneswarm.geo import GeoOrigin
from droneswarm.world import LandmarkEstimate, WorldModel


def _world() -> WorldModel:
    lm = LandmarkEstimate(3, np.array([1.0, 2.0, 0.0]), np.eye(3) * 0.04, 10, 1, "information-sum")
    return WorldModel(version=2, time_us=5, origin=GeoOrigin(47.0, 8.0, 400.0), landmarks={3: lm})


def test_pickle_round_trip_keeps_everything() -> None:
    w = _world()
    w2 = pickle.loads(pickle.dumps(w))
    assert w2.version == 2 and w2.origin == w.origin
    assert np.array_equal(w2.landmarks[3].position_m, w.landmarks[3].position_m)
    assert w2.landmarks[3].sigma_m == pytest.approx(0.2)


def test_snapshot_is_read_only() -> None:
    w = _world()
    with pytest.raises(TypeError):
        w.landmarks[4] = w.landmarks[3]  # type: ignore[index]
    with pytest.raises(ValueError):
        w.landmarks[3].position_m[0] = 9.0
