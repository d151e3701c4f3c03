"""Fixtures for the ArduCopter SITL tests: instances on free loopback ports, stopped by pid."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from ardupilot_sitl import ArduPilotSitl, missing_reason


@pytest.fixture
def ardupilot_sitl(tmp_path: Path) -> Iterator[Callable[..., ArduPilotSitl]]:
    """Factory: `ardupilot_sitl(n, home=..., spacing_m=...)` starts n instances."""
    reason = missing_reason()
    if reason is not None:
        pytest.skip(reason)
    started: list[ArduPilotSitl] = []

    def start(n: int = 1, **kwargs: object) -> ArduPilotSitl:
        sitl = ArduPilotSitl(tmp_path / f"sitl{len(started)}", n, **kwargs)  # type: ignore[arg-type]
        started.append(sitl)
        return sitl.__enter__()

    yield start
    for s in started:
        s.__exit__(None, None, None)
