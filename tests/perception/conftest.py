"""Fixtures for the perception tests: a survey camera and drone poses."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from droneswarm.perception import PinholeCamera

PoseFactory = Callable[..., np.ndarray]


def world_from_body(
    north_m: float,
    east_m: float,
    alt_m: float,
    roll_rad: float = 0.0,
    pitch_rad: float = 0.0,
    yaw_rad: float = 0.0,
) -> np.ndarray:
    """(4,4) body FRD -> world NED pose of a drone `alt_m` above the ground (z = 0)."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("ZYX", [yaw_rad, pitch_rad, roll_rad]).as_matrix()
    pose[:3, 3] = (north_m, east_m, -alt_m)
    return pose


@pytest.fixture
def camera() -> PinholeCamera:
    """The sitl default: 640x480, 70 degrees horizontal field of view."""
    return PinholeCamera.from_hfov(640, 480, 70.0)


@pytest.fixture
def drone_pose() -> PoseFactory:
    return world_from_body
