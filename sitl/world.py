"""The simulated world: AprilTag landmarks and moving ground targets (ground truth).

Tags sit still at world NED positions; a target either moves at constant velocity from
its start or loops through its waypoints at constant speed. Everything here is a pure
function of sim time, so any part of the simulator (or a test) can ask where a target
was at any instant.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.scenario import Scenario, Target


class TargetMotion:
    """Where one ground target is at a given sim time."""

    def __init__(self, spec: Target) -> None:
        self.id = spec.id
        self._start = np.array(spec.start_ned_m, dtype=float)
        self._velocity = np.array(spec.velocity_ned_mps, dtype=float)
        self._speed = spec.speed_mps
        pts = np.array(spec.waypoints_ned_m, dtype=float).reshape(-1, 3)
        self._loop = pts if len(pts) >= 2 else None
        if self._loop is not None:
            closed = np.vstack([pts, pts[:1]])
            seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
            self._seg_len = seg
            self._cum = np.concatenate([[0.0], np.cumsum(seg)])
            self._closed = closed

    def position_m(self, time_s: float) -> np.ndarray:
        """(3,) world NED position at sim time time_s."""
        if self._loop is None:
            return self._start + self._velocity * time_s
        total = float(self._cum[-1])
        if total <= 0.0:
            return self._closed[0].copy()
        s = math.fmod(self._speed * time_s, total)
        i = int(np.searchsorted(self._cum, s, side="right") - 1)
        i = min(max(i, 0), len(self._seg_len) - 1)
        frac = (s - self._cum[i]) / self._seg_len[i] if self._seg_len[i] > 0 else 0.0
        return self._closed[i] + frac * (self._closed[i + 1] - self._closed[i])

    def velocity_mps(self, time_s: float) -> np.ndarray:
        """(3,) world NED velocity at sim time time_s."""
        if self._loop is None:
            return self._velocity.copy()
        dt = 1e-3
        return (self.position_m(time_s + dt) - self.position_m(time_s)) / dt


class World:
    """Tags and targets of a scenario."""

    def __init__(self, scenario: Scenario) -> None:
        self.tag_size_m = scenario.tag_size_m
        self.tags: dict[int, np.ndarray] = {
            t.id: np.array(t.position_ned_m, dtype=float) for t in scenario.tags
        }
        self.tag_ids = np.array(sorted(self.tags), dtype=int)
        self.tag_positions_m = np.array([self.tags[i] for i in self.tag_ids]).reshape(
            -1, 3
        )  # (N,3), rows in tag_ids order
        self.targets: dict[int, TargetMotion] = {g.id: TargetMotion(g) for g in scenario.targets}
