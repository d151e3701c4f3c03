"""What the vehicle believes about itself: odometry in its local frame, and GPS.

The local odometry frame is the world frame moved to the vehicle's start and rotated by
its yaw offset (`world_from_local`). While GPS aids the estimate, odometry equals the true
local position (plus white noise on each report). Without GPS (GPS-denied from the start,
or after a GPS loss) the estimate integrates the true velocity rotated by a yaw error that
random-walks, plus a horizontal position random walk: the drift a visual-inertial
odometry shows. `offset_m` = estimate - truth (local frame) is what the position
controller corrects by, so the vehicle flies where it *believes* the setpoint is.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.geometry import rot_z, se3
from sitl.scenario import Vehicle


class Odometry:
    """Drifting local position / yaw estimate of one vehicle."""

    def __init__(self, spec: Vehicle, rng: np.random.Generator) -> None:
        self._rng = rng
        self.yaw_offset_rad = math.radians(spec.local_frame.yaw_offset_deg)
        self.start_m = np.array(spec.start_ned_m, dtype=float)
        self.world_from_local = se3(rot_z(self.yaw_offset_rad), self.start_m)
        self._c, self._s = math.cos(self.yaw_offset_rad), math.sin(self.yaw_offset_rad)
        self._start = (float(self.start_m[0]), float(self.start_m[1]), float(self.start_m[2]))
        self._block = np.empty((0, 3))
        self._k = 0
        self._drift_sigma = spec.odometry.drift_m_per_sqrt_s
        self._yaw_sigma = math.radians(spec.odometry.yaw_drift_deg_per_sqrt_s)
        self.noise_std_m = spec.odometry.noise_std_m
        self.offset_m = np.zeros(3)  # estimate - truth, local frame
        self.yaw_error_rad = 0.0
        self.aided = spec.gps.enabled

    # plain-float rotations: these run several times per vehicle per physics step

    def to_local(self, world_m: np.ndarray) -> np.ndarray:
        """(3,) world NED -> (3,) true local-frame position."""
        c, s = self._c, self._s
        dx = float(world_m[0]) - self._start[0]
        dy = float(world_m[1]) - self._start[1]
        return np.array([c * dx + s * dy, -s * dx + c * dy, float(world_m[2]) - self._start[2]])

    def vector_to_local(self, world_v: np.ndarray) -> np.ndarray:
        """(3,) world vector -> local frame (rotation only)."""
        c, s = self._c, self._s
        x, y = float(world_v[0]), float(world_v[1])
        return np.array([c * x + s * y, -s * x + c * y, float(world_v[2])])

    def vector_to_world(self, local_v: np.ndarray) -> np.ndarray:
        c, s = self._c, self._s
        x, y = float(local_v[0]), float(local_v[1])
        return np.array([c * x - s * y, s * x + c * y, float(local_v[2])])

    def to_world(self, local_m: np.ndarray) -> np.ndarray:
        """(3,) local-frame position -> (3,) world NED."""
        w = self.vector_to_world(local_m)
        w[0] += self._start[0]
        w[1] += self._start[1]
        w[2] += self._start[2]
        return w

    def _normals(self) -> np.ndarray:
        """Three standard normals from a pre-drawn block (one RNG call per 512 steps)."""
        if self._k >= len(self._block):
            self._block = self._rng.standard_normal((512, 3))
            self._k = 0
        row = self._block[self._k]
        self._k += 1
        return row

    def step(self, dt_s: float, vel_world_mps: list[float]) -> None:
        """Integrate the drift over dt_s (nothing while GPS aids the estimate)."""
        if self.aided or (self._drift_sigma == 0.0 and self._yaw_sigma == 0.0):
            return
        c0, s0 = self._c, self._s
        vx, vy = vel_world_mps[0], vel_world_mps[1]
        lx, ly = c0 * vx + s0 * vy, -s0 * vx + c0 * vy  # velocity in the local frame
        c, s = math.cos(self.yaw_error_rad), math.sin(self.yaw_error_rad)
        n = self._normals()
        sq = math.sqrt(dt_s)
        self.offset_m[0] += (c * lx - s * ly - lx) * dt_s + self._drift_sigma * sq * n[0]
        self.offset_m[1] += (s * lx + c * ly - ly) * dt_s + self._drift_sigma * sq * n[1]
        self.yaw_error_rad += self._yaw_sigma * sq * float(n[2])

    def estimate_local(self, world_m: np.ndarray) -> np.ndarray:
        """(3,) local-frame position the vehicle believes it is at (no white noise)."""
        return self.to_local(world_m) + self.offset_m

    def yaw_local_rad(self, yaw_world_rad: float) -> float:
        return yaw_world_rad - self.yaw_offset_rad + self.yaw_error_rad


class BatteryModel:
    """A 4S LiPo that drains linearly with flight time (and slowly when idle)."""

    CELLS = 4

    def __init__(
        self,
        spec_capacity_mah: float,
        drain_pct_per_min: float,
        idle_drain_pct_per_min: float,
        start_pct: float,
    ) -> None:
        self.capacity_mah = spec_capacity_mah
        self._drain = drain_pct_per_min / 60.0
        self._idle = idle_drain_pct_per_min / 60.0
        self.remaining_pct = start_pct
        self.consumed_mah = 0.0
        self.current_a = 0.0

    def step(self, dt_s: float, flying: bool) -> None:
        rate_pct_s = self._drain if flying else self._idle
        used = min(self.remaining_pct, rate_pct_s * dt_s)
        self.remaining_pct -= used
        mah = used / 100.0 * self.capacity_mah
        self.consumed_mah += mah
        self.current_a = rate_pct_s / 100.0 * self.capacity_mah * 3.6  # mAh/s -> A

    @property
    def voltage_v(self) -> float:
        frac = self.remaining_pct / 100.0
        return self.CELLS * (3.5 + 0.7 * frac)
