"""Fixtures of the mapping tests: one seeded synthetic 4-drone world per module."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from synthetic import World, make_world  # noqa: E402


@pytest.fixture(scope="module")
def world() -> World:
    return make_world(seed=0)
