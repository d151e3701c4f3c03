"""Fixtures for the droneswarm.logs tests (helpers live in logs_fixtures.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from logs_fixtures import write_full_log


@pytest.fixture
def full_log(tmp_path: Path) -> Path:
    path = tmp_path / "flight.mcap"
    write_full_log(path)
    return path
