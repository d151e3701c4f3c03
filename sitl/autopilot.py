"""Flight logic of a sim vehicle: arming, modes, takeoff, land, RTL, mission execution.

No MAVLink here: the vehicle module turns commands into calls on Autopilot and its
events (item reached, current item changed, text) into messages. The autopilot navigates
in what it believes is its local frame (sitl.sensors.Odometry): a setpoint in local
coordinates becomes a world setpoint through the vehicle's drifting estimate, so a
GPS-denied vehicle flies a rotated, drifting version of what it was told, as a real one
would. Mission positions in global frames are read relative to the vehicle's home
(its start point): a vehicle with GPS knows its heading, a GPS-denied one assumes its
local axes are north/east/down.

Modes are droneswarm's canonical names (droneswarm.mavlink.modes): GUIDED (hold / go to),
AUTO (mission), TAKEOFF, LAND, RTL.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from droneswarm.geo import GeoOrigin
from sitl.dynamics import Multicopter, Setpoint
from sitl.mission_server import GLOBAL_FRAMES, LOCAL_FRAMES
from sitl.params import ParamTable
from sitl.sensors import Odometry

LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

MISSION_NO_MISSION = 1
MISSION_NOT_STARTED = 2
MISSION_ACTIVE = 3
MISSION_PAUSED = 4
MISSION_COMPLETE = 5

from droneswarm.mavlink.enums import MAV_CMD_DO_CHANGE_SPEED as CMD_DO_CHANGE_SPEED  # noqa: E402
from droneswarm.mavlink.enums import MAV_CMD_NAV_DELAY as CMD_NAV_DELAY  # noqa: E402
from droneswarm.mavlink.enums import MAV_CMD_NAV_LAND as CMD_LAND  # noqa: E402
from droneswarm.mavlink.enums import MAV_CMD_NAV_LOITER_TIME as CMD_LOITER_TIME  # noqa: E402
from droneswarm.mavlink.enums import MAV_CMD_NAV_LOITER_UNLIM as CMD_LOITER_UNLIM  # noqa: E402
from droneswarm.mavlink.enums import MAV_CMD_NAV_RETURN_TO_LAUNCH as CMD_RTL  # noqa: E402
from droneswarm.mavlink.enums import MAV_CMD_NAV_TAKEOFF as CMD_TAKEOFF  # noqa: E402
from droneswarm.mavlink.enums import MAV_CMD_NAV_WAYPOINT as CMD_WAYPOINT  # noqa: E402

RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_FAILED = 4

FLYABLE_MODES = {"GUIDED", "AUTO", "TAKEOFF", "LAND", "RTL"}
HOLD_ALIASES = {"POSCTL", "ALTCTL", "MANUAL", "OFFBOARD", "READY"}
MAX_DISTANCE_M = 100_000.0  # farther setpoints are refused (or held, in a mission)
MAX_ALT_M = 1000.0


@dataclass
class AutopilotEvents:
    item_reached: Callable[[int], None]
    current_changed: Callable[[int], None]
    text: Callable[[int, str], None]  # (MAV_SEVERITY, text)


class Autopilot:
    """Modes, mission executor and arming logic over a Multicopter."""

    def __init__(
        self,
        mc: Multicopter,
        odom: Odometry,
        params: ParamTable,
        home_geo: GeoOrigin,
        knows_heading: bool,
        events: AutopilotEvents,
    ) -> None:
        self.mc = mc
        self.odom = odom
        self.params = params
        self.home_geo = home_geo
        self._knows_heading = knows_heading
        self._ev = events
        self.armed = False
        self.mode = "GUIDED"
        self.landed_state = LANDED_ON_GROUND
        self.mission: list[Any] = []
        self.current_seq = 0
        self.mission_state = MISSION_NO_MISSION
        self.mission_speed_mps: float | None = None
        self._target_local: np.ndarray | None = None  # GUIDED / TAKEOFF / LAND hold point
        self._phase = ""  # per-mode sub state
        self._hold_until_us = 0
        self._landed_since_us: int | None = None
        self._item_reached_sent = -1
        self.now_us = 0

    # --- beliefs ------------------------------------------------------------------------

    def est_local(self) -> np.ndarray:
        return self.odom.estimate_local(np.asarray(self.mc.pos))

    @property
    def target_local_m(self) -> np.ndarray | None:
        """(3,) the point it is flying to / holding, local frame; None when it has none."""
        return None if self._target_local is None else self._target_local.copy()

    @property
    def in_air(self) -> bool:
        return self.landed_state != LANDED_ON_GROUND

    # --- commands -----------------------------------------------------------------------

    def arm(self, force: bool = False) -> int:
        if self.armed:
            return RESULT_ACCEPTED
        if not self.mc.on_ground and not force:
            return RESULT_DENIED
        self.armed = True
        self._landed_since_us = self.now_us
        if self.mode == "AUTO" and self.mission:
            self.mission_state = MISSION_ACTIVE
            self._phase = ""
        return RESULT_ACCEPTED

    def disarm(self, force: bool = False) -> int:
        if not self.armed:
            return RESULT_ACCEPTED
        if self.in_air and not force:
            return RESULT_DENIED
        self.armed = False
        self._target_local = None
        return RESULT_ACCEPTED

    def set_mode(self, name: str) -> int:
        name = "GUIDED" if name in HOLD_ALIASES else name
        if name not in FLYABLE_MODES:
            return RESULT_DENIED
        if name == "TAKEOFF":
            return self.takeoff(None)
        if name == "LAND":
            return self.land()
        if name == "RTL":
            return self.rtl()
        if name == "AUTO":
            return self.mission_start(None)
        self.mode = "GUIDED"
        self._phase = ""
        self._hold_here()
        if self.mission_state == MISSION_ACTIVE:
            self.mission_state = MISSION_PAUSED
        return RESULT_ACCEPTED

    def takeoff(self, alt_rel_m: float | None) -> int:
        if not self.armed:
            return RESULT_DENIED
        alt = self.params.get("MIS_TAKEOFF_ALT") if alt_rel_m is None else alt_rel_m
        if not 0.5 < alt <= MAX_ALT_M:
            return RESULT_DENIED
        est = self.est_local()
        self._target_local = np.array([est[0], est[1], -alt])
        self.mode = "TAKEOFF"
        self._phase = "climb"
        return RESULT_ACCEPTED

    def land(self) -> int:
        est = self.est_local()
        self._target_local = np.array([est[0], est[1], est[2]])
        self.mode = "LAND"
        self._phase = "descend"
        if self.mission_state == MISSION_ACTIVE:
            self.mission_state = MISSION_PAUSED
        return RESULT_ACCEPTED

    def rtl(self) -> int:
        if not self.armed or not self.in_air:
            return RESULT_DENIED
        self.mode = "RTL"
        self._phase = "climb"
        if self.mission_state == MISSION_ACTIVE:
            self.mission_state = MISSION_PAUSED
        return RESULT_ACCEPTED

    def goto_local(self, target_local: np.ndarray) -> int:
        """GUIDED go-to (DO_REPOSITION, SET_POSITION_TARGET_*)."""
        target = np.asarray(target_local, dtype=float)
        if not self.armed or not self.in_air:
            return RESULT_DENIED
        if target.shape != (3,) or not np.all(np.abs(target) < MAX_DISTANCE_M):
            return RESULT_DENIED  # NaN, infinite or absurd: refuse, never poison the state
        self.mode = "GUIDED"
        self._phase = ""
        self._target_local = target.copy()
        return RESULT_ACCEPTED

    def mission_start(self, first_seq: int | None) -> int:
        if not self.mission:
            return RESULT_DENIED
        if first_seq is not None:
            if not 0 <= first_seq < len(self.mission):
                return RESULT_DENIED
            self._set_current(first_seq)
        elif self.mission_state == MISSION_COMPLETE or self.current_seq >= len(self.mission):
            self._set_current(0)
        self.mode = "AUTO"
        self._phase = ""
        self.mission_state = MISSION_ACTIVE if self.armed else MISSION_NOT_STARTED
        return RESULT_ACCEPTED

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.mission):
            return False
        self._set_current(seq)
        self._phase = ""
        if self.mission_state == MISSION_COMPLETE:
            self.mission_state = MISSION_ACTIVE if self.mode == "AUTO" else MISSION_NOT_STARTED
        return True

    def set_speed(self, speed_mps: float) -> int:
        if not speed_mps > 0.0:
            return RESULT_DENIED
        self.mission_speed_mps = min(speed_mps, self.mc.limits.max_speed_mps)
        return RESULT_ACCEPTED

    def mission_changed(self, items: list[Any]) -> None:
        self.mission = list(items)
        self._item_reached_sent = -1
        self.mission_speed_mps = None
        self.mission_state = MISSION_NOT_STARTED if items else MISSION_NO_MISSION
        if self.mode == "AUTO":
            self.mode = "GUIDED"
            self._hold_here()
        self._set_current(0)

    # --- conversions --------------------------------------------------------------------

    def item_local(self, frame: int, x: int, y: int, z: float) -> np.ndarray:
        """A mission/command position -> (3,) local NED target, current pos where unset."""
        est = self.est_local()
        out = est.copy()
        if frame in GLOBAL_FRAMES:
            lat, lon = x / 1e7, y / 1e7
            if x != 0 or y != 0:
                h = self.home_geo.to_ned(lat, lon, self.home_geo.alt_m)
                if self._knows_heading:
                    h = self.odom.vector_to_local(h)
                out[0], out[1] = h[0], h[1]
            if math.isfinite(z):
                out[2] = -(z - self.home_geo.alt_m) if frame in (0, 5) else -z
        elif frame in LOCAL_FRAMES:
            dx, dy = x / 1e4, y / 1e4
            if frame == 7:
                out = est + np.array([dx, dy, z if math.isfinite(z) else 0.0])
            else:
                out = np.array([dx, dy, z if math.isfinite(z) else est[2]])
        return out

    # --- the loop -----------------------------------------------------------------------

    def step(self, dt_s: float, now_us: int) -> None:
        self.now_us = now_us
        sp = self._setpoint(now_us)
        self.mc.step(dt_s, sp)
        self._update_landed(now_us)

    def _cruise_mps(self) -> float:
        return float(self.params.get("MPC_XY_CRUISE"))

    def _sp(self, local: np.ndarray, speed: float | None = None) -> Setpoint:
        w = self.odom.to_world(local - self.odom.offset_m)
        return Setpoint(float(w[0]), float(w[1]), float(w[2]), speed or self._cruise_mps())

    def _safe_item_local(self, frame: int, x: int, y: int, z: float) -> np.ndarray:
        """item_local, but an absurd position (e.g. z = 1e30) holds where the vehicle is."""
        tgt = self.item_local(frame, x, y, z)
        if not np.all(np.abs(tgt) < MAX_DISTANCE_M) or -tgt[2] > MAX_ALT_M:
            return self.est_local()
        return tgt

    def _hold_here(self) -> None:
        est = self.est_local()
        self._target_local = est.copy() if self.in_air else None

    def _near(self, local: np.ndarray, radius_m: float, vertical_m: float = 0.7) -> bool:
        est = self.est_local()
        return bool(
            math.hypot(est[0] - local[0], est[1] - local[1]) <= radius_m
            and abs(est[2] - local[2]) <= vertical_m
        )

    def _setpoint(self, now_us: int) -> Setpoint | None:
        if not self.armed:
            return None
        mode = self.mode
        if mode == "TAKEOFF":
            assert self._target_local is not None
            if self._near(self._target_local, 1.0, 0.3):
                self.mode = "GUIDED"
                self._ev.text(6, "Takeoff complete")
            return self._sp(self._target_local, self.mc.limits.max_climb_mps)
        if mode == "LAND":
            return self._land_sp()
        if mode == "RTL":
            return self._rtl_sp()
        if mode == "AUTO":
            return self._mission_sp(now_us)
        if self._target_local is None:
            return None if self.mc.on_ground else self._sp(self.est_local())
        return self._sp(self._target_local)

    def _land_sp(self) -> Setpoint:
        est = self.est_local()
        assert self._target_local is not None
        # descend at MPC_LAND_SPEED: a setpoint below the ground, speed-capped vertically
        speed = float(self.params.get("MPC_LAND_SPEED"))
        tgt = np.array([self._target_local[0], self._target_local[1], est[2] + speed * 2.0])
        sp = self._sp(tgt)
        sp.down_m = min(sp.down_m, self.mc.pos[2] + speed)
        return sp

    def _rtl_sp(self) -> Setpoint:
        est = self.est_local()
        rtl_alt = max(float(self.params.get("RTL_RETURN_ALT")), -float(est[2]))
        home = np.array([0.0, 0.0, -rtl_alt])
        if self._phase == "climb":
            tgt = np.array([est[0], est[1], -rtl_alt])
            if self._near(tgt, 5.0, 1.0):
                self._phase = "return"
            return self._sp(tgt, self.mc.limits.max_climb_mps)
        if self._phase == "return":
            if self._near(home, 1.0, 1.5):
                self._phase = "descend"
                self._target_local = home
            return self._sp(np.array([0.0, 0.0, self._target_alt_keep(est, rtl_alt)]))
        self._target_local = np.array([0.0, 0.0, est[2]])
        return self._land_sp()

    @staticmethod
    def _target_alt_keep(est: np.ndarray, rtl_alt: float) -> float:
        return min(float(est[2]), -rtl_alt)

    def _set_current(self, seq: int) -> None:
        if seq != self.current_seq:
            self.current_seq = seq
            self._ev.current_changed(seq)

    def _reached(self, seq: int) -> None:
        if self._item_reached_sent != seq:
            self._item_reached_sent = seq
            self._ev.item_reached(seq)

    def _advance(self) -> None:
        self._phase = ""
        if self.current_seq + 1 >= len(self.mission):
            self.mission_state = MISSION_COMPLETE
            self._ev.text(6, "Mission finished")
            return
        self._set_current(self.current_seq + 1)

    def _mission_sp(self, now_us: int) -> Setpoint | None:
        if self.mission_state in (MISSION_COMPLETE, MISSION_NO_MISSION) or not self.mission:
            if self._target_local is None and not self.mc.on_ground:
                self._hold_here()
            return None if self._target_local is None else self._sp(self._target_local)
        self.mission_state = MISSION_ACTIVE
        # process non-NAV items instantly (bounded: at most the whole list once)
        for _ in range(len(self.mission)):
            item = self.mission[self.current_seq]
            if item.command in (
                CMD_WAYPOINT,
                CMD_LOITER_UNLIM,
                CMD_LOITER_TIME,
                CMD_RTL,
                CMD_LAND,
                CMD_TAKEOFF,
            ):
                break
            if item.command == CMD_DO_CHANGE_SPEED and item.param2 > 0:
                self.set_speed(float(item.param2))
            self._reached(self.current_seq)
            self._advance()
            if self.mission_state == MISSION_COMPLETE:
                return self._mission_sp(now_us)
        item = self.mission[self.current_seq]
        speed = self.mission_speed_mps or self._cruise_mps()
        if self.mc.on_ground and item.command not in (CMD_TAKEOFF, CMD_LAND, CMD_RTL):
            if self._phase != "implicit_takeoff":  # PX4 climbs to MIS_TAKEOFF_ALT first
                est = self.est_local()
                self._target_local = np.array(
                    [est[0], est[1], -float(self.params.get("MIS_TAKEOFF_ALT"))]
                )
                self._phase = "implicit_takeoff"
        if self._phase == "implicit_takeoff":
            assert self._target_local is not None
            if self._near(self._target_local, 2.0, 0.5):
                self._phase = ""
            return self._sp(self._target_local, self.mc.limits.max_climb_mps)
        if item.command == CMD_TAKEOFF:
            if not self._phase:
                est = self.est_local()
                tgt = self._safe_item_local(item.frame, item.x, item.y, item.z)
                if item.x == 0 and item.y == 0:
                    tgt[0], tgt[1] = est[0], est[1]
                self._target_local = tgt
                self._phase = "climb"
            assert self._target_local is not None
            if self._near(self._target_local, 2.0, 0.5):
                self._reached(self.current_seq)
                self._advance()
            return self._sp(self._target_local, self.mc.limits.max_climb_mps)
        if item.command in (CMD_LAND, CMD_RTL):
            if item.command == CMD_RTL:
                self.rtl()
                self._reached(self.current_seq)
                self.mission_state = MISSION_COMPLETE
                return self._rtl_sp()
            if not self._phase:
                self._target_local = self._safe_item_local(item.frame, item.x, item.y, float("nan"))
                self._phase = "approach"
            assert self._target_local is not None
            if self._phase == "approach":
                if self._near(self._target_local, 1.0, 1.0):
                    self._phase = "descend"
                else:
                    return self._sp(self._target_local, speed)
            if self.mc.on_ground:
                self._reached(self.current_seq)
                self.mission_state = MISSION_COMPLETE
                self._target_local = None
                return None
            return self._land_sp()
        if item.command == CMD_NAV_DELAY:
            if not self._phase:
                est = self.est_local()
                self._target_local = est.copy() if self.in_air else None
                self._hold_until_us = now_us + int(max(0.0, float(item.param1)) * 1e6)
                self._phase = "hold"
            if now_us >= self._hold_until_us:
                self._reached(self.current_seq)
                self._advance()
            return None if self._target_local is None else self._sp(self._target_local)
        # WAYPOINT / LOITER_*: go there, then hold
        if not self._phase:
            self._target_local = self._safe_item_local(item.frame, item.x, item.y, item.z)
            self._phase = "goto"
        assert self._target_local is not None
        if self._phase == "goto":
            radius = float(item.param2) if item.command == CMD_WAYPOINT else 0.0
            if not radius > 0.0:
                radius = float(self.params.get("NAV_ACC_RAD"))
            if self._near(self._target_local, radius, 1.0):
                self._reached(self.current_seq)
                hold_s = (
                    float(item.param1) if item.command in (CMD_WAYPOINT, CMD_LOITER_TIME) else 0.0
                )
                self._hold_until_us = now_us + int(max(0.0, hold_s) * 1e6)
                self._phase = "hold"
        if (
            self._phase == "hold"
            and item.command != CMD_LOITER_UNLIM
            and now_us >= self._hold_until_us
        ):
            self._advance()
        return self._sp(self._target_local, speed)

    def _update_landed(self, now_us: int) -> None:
        if not self.armed:
            self.landed_state = LANDED_ON_GROUND if self.mc.on_ground else LANDED_IN_AIR
            return
        alt = -self.mc.pos[2]
        if self.mc.on_ground and alt < 0.1:
            if self.landed_state != LANDED_ON_GROUND and self.mode in ("LAND", "RTL", "AUTO"):
                self._landed_since_us = now_us
                self._ev.text(6, "Landing detected")
            self.landed_state = LANDED_ON_GROUND
            if self.mode in ("LAND", "RTL") or (
                self.mode == "AUTO" and self.mission_state == MISSION_COMPLETE
            ):
                since = self._landed_since_us or now_us
                delay_us = int(float(self.params.get("COM_DISARM_LAND")) * 1e6)
                if now_us - since >= delay_us:
                    self.armed = False
                    self._target_local = None
                    self._ev.text(6, "Disarmed after landing")
            return
        self._landed_since_us = None
        if self.mode == "TAKEOFF" or (
            self.mode == "AUTO" and self._phase in ("climb", "implicit_takeoff")
        ):
            self.landed_state = LANDED_TAKEOFF if alt < 1.0 else LANDED_IN_AIR
        elif (
            self.mode == "LAND"
            or (self.mode == "RTL" and self._phase == "descend")
            or (self.mode == "AUTO" and self._phase == "descend")
        ):
            self.landed_state = LANDED_LANDING
        else:
            self.landed_state = LANDED_IN_AIR
