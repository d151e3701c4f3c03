"""compare_logs: bit-identical outputs pass, a one-ulp or -0.0 difference is named."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from logs_fixtures import T0_US, sample_world

from droneswarm.logs import FlightRecorder, compare_logs
from droneswarm.world import WorldModel


def _log(path: Path, worlds: list[WorldModel]) -> Path:
    with FlightRecorder(path, config={}) as rec:
        for w in worlds:
            rec.write_world(w)
    return path


def test_identical_worlds_compare_equal(tmp_path: Path) -> None:
    worlds = [sample_world(k, T0_US + k) for k in range(1, 4)]
    a, b = _log(tmp_path / "a.mcap", worlds), _log(tmp_path / "b.mcap", worlds)
    cmp = compare_logs(a, b)
    assert cmp.equal and cmp.counts == {"/swarm/world": (3, 3)}
    assert str(cmp).startswith("identical")


def test_one_ulp_and_negative_zero_are_differences(tmp_path: Path) -> None:
    worlds = [sample_world(k, T0_US + k) for k in range(1, 4)]
    a = _log(tmp_path / "a.mcap", worlds)
    w = worlds[1]
    lm = w.landmarks[2]
    pos = lm.position_m.copy()
    pos[1] = np.nextafter(pos[1], np.inf)
    changed = dataclasses.replace(w, landmarks={**w.landmarks,
                                                2: dataclasses.replace(lm, position_m=pos)})
    b = _log(tmp_path / "b.mcap", [worlds[0], changed, worlds[2]])
    cmp = compare_logs(a, b)
    assert not cmp.equal
    assert "message #1" in cmp.differences[0] and ".landmarks[1].position_m[1]" in str(cmp)
    zero = w
    d0 = zero.drones[1]
    p0 = d0.position_m.copy()
    p0[0] = 0.0
    p1 = p0.copy()
    p1[0] = -0.0
    za, zb = (dataclasses.replace(zero, drones={**zero.drones,
                                                1: dataclasses.replace(d0, position_m=p)})
              for p in (p0, p1))
    c2 = compare_logs(_log(tmp_path / "za.mcap", [za]), _log(tmp_path / "zb.mcap", [zb]))
    assert not c2.equal and "0.0 vs -0.0" in str(c2)
    c3 = compare_logs(a, _log(tmp_path / "short.mcap", worlds[:2]))
    assert not c3.equal and "3 messages vs 2" in str(c3)
