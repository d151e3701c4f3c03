"""Shared test fixtures: where the public data lives."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def shared_data_dir() -> Path:
    """../shared/data beside the checkout, or $DRONESWARM_SHARED_DATA."""
    env = os.environ.get("DRONESWARM_SHARED_DATA")
    return Path(env) if env else ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = shared_data_dir()
    if not d.is_dir():
        pytest.skip(f"public data folder {d} is missing (set DRONESWARM_SHARED_DATA)")
    return d
