"""Shared test fixtures: where the public data lives; hypothesis derandomized."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parent.parent

# Every property test draws the same examples on every run and machine (tests are
# deterministic): derandomized, and no example database, so a failure found once is not
# replayed only where it was found. A test's own @settings keeps these unless it says.
settings.register_profile("droneswarm", derandomize=True, database=None)
settings.load_profile("droneswarm")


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
