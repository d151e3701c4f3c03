"""Exact JSON for floats and arrays: what is written is bit-for-bit what is read back.

Python's json writes a float as its shortest round-trip repr, so finite doubles survive
exactly (-0.0 included). JSON has no NaN or infinity, so those become the strings "NaN",
"Infinity", "-Infinity" (still valid JSON for Foxglove and Node.js). Arrays are nested
lists of their elements; the reader restores the float64 array, shape from the nesting.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

_NONFINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def f2j(x: float) -> float | str:
    """A float as exact JSON: itself if finite, else "NaN" / "Infinity" / "-Infinity"."""
    x = float(x)
    if math.isfinite(x):
        return x
    if math.isnan(x):
        return "NaN"
    return "Infinity" if x > 0 else "-Infinity"


def j2f(v: float | int | str) -> float:
    """Inverse of f2j."""
    if isinstance(v, str):
        try:
            return _NONFINITE[v]
        except KeyError as e:
            raise ValueError(f"not a float: {v!r}") from e
    return float(v)


def a2j(a: np.ndarray) -> Any:
    """A float array of any shape as nested lists of exact JSON floats."""
    arr = np.asarray(a, dtype=float)
    if bool(np.isfinite(arr).all()):
        return arr.tolist()
    return _map(arr.tolist())


def j2a(v: Any) -> np.ndarray:
    """Inverse of a2j: a float64 array."""
    return np.array(_unmap(v), dtype=float)


def _map(v: Any) -> Any:
    return [_map(x) for x in v] if isinstance(v, list) else f2j(v)


def _unmap(v: Any) -> Any:
    return [_unmap(x) for x in v] if isinstance(v, list) else j2f(v)


def dumps(obj: Any) -> bytes:
    """Compact UTF-8 JSON; raises ValueError on a stray NaN (use f2j / a2j for floats)."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
