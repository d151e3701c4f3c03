"""Fixtures for the sitl tests: raw ground stations that are always closed."""

from __future__ import annotations

import sys
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from sitl_gcs import RawGcs  # noqa: E402

GcsFactory = Callable[..., Awaitable[RawGcs]]


@pytest.fixture
async def make_gcs() -> AsyncIterator[GcsFactory]:
    """make_gcs(port, key=None) -> a RawGcs that has sent one heartbeat; closed at the end."""
    made: list[RawGcs] = []

    async def _make(port: int, key: bytes | None = None) -> RawGcs:
        g = await RawGcs.connect(port, key=key)
        made.append(g)
        g.heartbeat()
        return g

    yield _make
    for g in made:
        g.close()
