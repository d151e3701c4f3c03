"""Boundary checks shared by the perception modules: shape, dtype and finiteness.

Each helper returns a float64 copy-or-view of the argument or raises PerceptionError
naming the argument, so public functions validate in one line per input.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from droneswarm.perception.errors import PerceptionError


def float_array(name: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """`value` as a finite float64 array of `shape` (None = any length on that axis)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PerceptionError(f"{name}: not a numeric array ({exc})") from None
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        want_s = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise PerceptionError(f"{name}: expected shape {want_s}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PerceptionError(f"{name}: contains NaN or infinite values")
    return arr


def finite_float(name: str, value: Any, *, min_value: float | None = None) -> float:
    """`value` as a finite float, optionally >= min_value."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise PerceptionError(f"{name}: expected a number, got {value!r}") from None
    if not np.isfinite(out):
        raise PerceptionError(f"{name}: must be finite, got {out}")
    if min_value is not None and out < min_value:
        raise PerceptionError(f"{name}: must be >= {min_value}, got {out}")
    return out


def positive_float(name: str, value: Any) -> float:
    """`value` as a finite float > 0."""
    out = finite_float(name, value)
    if out <= 0.0:
        raise PerceptionError(f"{name}: must be > 0, got {out}")
    return out


def rigid_transform(name: str, value: Any) -> np.ndarray:
    """A (4,4) rigid transform: orthonormal rotation with det +1, bottom row [0 0 0 1]."""
    t = float_array(name, value, (4, 4))
    if not np.allclose(t[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise PerceptionError(f"{name}: bottom row must be [0, 0, 0, 1], got {t[3]}")
    rotation_matrix(name + "[:3, :3]", t[:3, :3])
    return t


def rotation_matrix(name: str, value: Any) -> np.ndarray:
    """A (3,3) rotation matrix (R^T R = I within 1e-6, det +1)."""
    r = float_array(name, value, (3, 3))
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) <= 0.0:
        raise PerceptionError(f"{name}: not a rotation matrix (orthonormal, det +1)")
    return r
