"""Geometry helpers for the simulator (NED world, FRD body, ZYX Euler angles).

The rotations are droneswarm.rotations' (the one copy, plain floats in the hot helpers:
the physics loop runs them for every vehicle at 50 Hz); se3 builds a transform.
"""

from __future__ import annotations

import numpy as np

from droneswarm.rotations import (
    euler_to_matrix,
    euler_to_quat_wxyz,
    quat_wxyz_to_matrix,
    rot_z,
    wrap_pi,
)

__all__ = ["euler_to_matrix", "euler_to_quat_wxyz", "quat_wxyz_to_matrix", "rot_z", "se3",
           "wrap_pi"]


def se3(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(4,4) homogeneous transform from a (3,3) rotation and a (3,) translation."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t
