"""bench/posegraph.py loaded as a module, for the tests that use its split and scoring."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[2]


def load_bench() -> ModuleType:
    """The bench module (loaded once; later calls get the same module)."""
    if "bench_posegraph" in sys.modules:
        return sys.modules["bench_posegraph"]
    spec = importlib.util.spec_from_file_location("bench_posegraph", ROOT / "bench/posegraph.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_posegraph"] = mod
    spec.loader.exec_module(mod)
    return mod
