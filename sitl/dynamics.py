"""Kinematic multicopter with a position controller (speed, climb and acceleration limits).

Not aerodynamics: the vehicle tracks a commanded position with a braking-distance speed
profile, its acceleration limited, and tilts (roll, pitch) in proportion to the
acceleration as a real multicopter must. Good enough for missions, camera footprints and
attitude-dependent detections; cheap enough for hundreds of vehicles per core.
State is world NED (z down, ground at z = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.geometry import wrap_pi
from sitl.scenario import Limits

G_MPS2 = 9.80665
_KP_POS = 1.0  # 1/s: speed per metre of error near the goal


@dataclass
class Setpoint:
    """Where the controller flies: world NED position, a speed cap, an optional yaw."""

    north_m: float
    east_m: float
    down_m: float
    speed_mps: float
    yaw_rad: float | None = None  # None: face the direction of travel


class Multicopter:
    """Point-mass state + controller. Floats, not arrays, for speed."""

    def __init__(self, limits: Limits, north_m: float, east_m: float, yaw_rad: float) -> None:
        self.limits = limits
        self.pos = [north_m, east_m, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.acc = [0.0, 0.0, 0.0]
        self.yaw_rad = yaw_rad
        self.yaw_rate_rad_s = 0.0
        self.roll_rad = 0.0
        self.pitch_rad = 0.0

    @property
    def on_ground(self) -> bool:
        return self.pos[2] >= -0.05 and self.vel[2] >= -0.05

    def step(self, dt_s: float, sp: Setpoint | None) -> None:
        """Advance dt_s towards sp (None: motors off, stay on the ground / fall)."""
        lim = self.limits
        if sp is None:
            vdes = [0.0, 0.0, lim.max_descent_mps if self.pos[2] < 0.0 else 0.0]
        else:
            vdes = self._desired_velocity(sp)
        a_max = lim.max_accel_mps2
        dv = [vdes[i] - self.vel[i] for i in range(3)]
        dvh = math.hypot(dv[0], dv[1])
        kh = min(1.0, a_max * dt_s / dvh) if dvh > 0 else 1.0
        kv = min(1.0, a_max * dt_s / abs(dv[2])) if dv[2] != 0 else 1.0
        new_v = [self.vel[0] + dv[0] * kh, self.vel[1] + dv[1] * kh, self.vel[2] + dv[2] * kv]
        self.acc = [(new_v[i] - self.vel[i]) / dt_s for i in range(3)]
        self.vel = new_v
        for i in range(3):
            self.pos[i] += self.vel[i] * dt_s
        if self.pos[2] > 0.0:  # the ground
            self.pos[2] = 0.0
            self.vel = [0.0, 0.0, 0.0] if sp is None else [self.vel[0], self.vel[1], 0.0]
        self._step_yaw(dt_s, sp)
        self._tilt()

    def _desired_velocity(self, sp: Setpoint) -> list[float]:
        lim = self.limits
        en = sp.north_m - self.pos[0]
        ee = sp.east_m - self.pos[1]
        ed = sp.down_m - self.pos[2]
        dh = math.hypot(en, ee)
        vmax = min(sp.speed_mps, lim.max_speed_mps)
        vh = min(vmax, math.sqrt(2.0 * 0.8 * lim.max_accel_mps2 * dh), _KP_POS * dh)
        vn, ve = (en / dh * vh, ee / dh * vh) if dh > 1e-6 else (0.0, 0.0)
        vd_brake = math.sqrt(2.0 * 0.8 * lim.max_accel_mps2 * abs(ed))
        vd = math.copysign(min(vd_brake, _KP_POS * abs(ed)), ed)
        vd = max(-lim.max_climb_mps, min(lim.max_descent_mps, vd))
        return [vn, ve, vd]

    def _step_yaw(self, dt_s: float, sp: Setpoint | None) -> None:
        target = None
        if sp is not None:
            if sp.yaw_rad is not None:
                target = sp.yaw_rad
            elif math.hypot(self.vel[0], self.vel[1]) > 1.0:
                target = math.atan2(self.vel[1], self.vel[0])
        if target is None:
            self.yaw_rate_rad_s = 0.0
            return
        max_rate = math.radians(self.limits.max_yaw_rate_deg_s)
        err = wrap_pi(target - self.yaw_rad)
        rate = max(-max_rate, min(max_rate, 2.0 * err))
        self.yaw_rate_rad_s = rate
        self.yaw_rad = wrap_pi(self.yaw_rad + rate * dt_s)

    def _tilt(self) -> None:
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        a_fwd = c * self.acc[0] + s * self.acc[1]
        a_right = -s * self.acc[0] + c * self.acc[1]
        self.pitch_rad = -math.atan2(a_fwd, G_MPS2)
        self.roll_rad = math.atan2(a_right, G_MPS2)

    def distance_to(self, north_m: float, east_m: float, down_m: float) -> float:
        return math.dist(self.pos, (north_m, east_m, down_m))
