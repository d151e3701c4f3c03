"""Pursuit: re-aim a drone at a moving target on every new world version.

A one-shot intercept (plan_intercept) flies to where the target was predicted to be when
the plan was made; a target that turns in the meantime is missed by metres. Pursuit
instead looks at each new world model and aims again:

- aim time: now + max(time to intercept, lead_s). Far away, the drone flies to where the
  target will be when it gets there (intercept.time_to_intercept, the planner's own);
  close by, it is pulled lead_s ahead of the target, the lag of a position controller
  chasing a moving set point plus the command's latency, so it keeps up instead of
  trailing behind.
- horizon: never predicted more than max_predict_s past the newest sighting. Constant
  velocity is a short-term guess (a target on a loop turns its corners); with the chaser
  overhead the track is refreshed by its own camera and the horizon stays short.
- re-aim: a new command only when the aim moved resend_m or resend_s went by, so the link
  carries a few commands a second, not one per world version.
- arrival: the drone's own estimate (the world model, not ground truth) within arrive_m
  of the target's predicted position now, on a track at most fresh_s old, and that
  distance plus k_sigma times the chaser's own frame sigma within the frame rule's radius
  (droneswarm.missions.own_frame: a GPS-denied chaser whose merged frame alone could put
  it more than 3 m off does not say it arrived).
- hold: once arrived, the drone follows the target: it is aimed at the target's position
  now led by its velocity times hold_lead_s (the position controller's lag, 1 s for a
  controller that flies 1 m/s per metre of error), re-aimed when that moved hold_resend_m,
  and never sent searching (a track a few seconds old over the target is the world
  model's latency, not a lost target).
- search: a drone that reached (within search_start_m) where a stale track (older than
  fresh_s) puts the target has nothing left to aim at; it climbs to its search altitude
  and flies an Archimedean spiral out of that point (rings search_spacing_m apart), out
  to search_radius_m and back in, and again, until a new sighting makes the track fresh;
  then it pursues from that altitude (the wider footprint keeps the target in view).
  search_geometry() derives the altitude and spacing from the camera: the highest
  altitude at which the whole image is within the camera's range, and rings a fraction
  of the footprint's short side apart (the drone's yaw is not known to the pattern). At
  the sitl camera (70 deg x 640 x 480 px, 60 m range) that is 42.9 m and 36.0 m, where
  the chase altitude of 20 m saw a footprint of 28 x 21 m.

Everything here is a pure function of the world models it is shown: deterministic and
testable without a vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from droneswarm.missions.errors import PlanningError
from droneswarm.missions.geometry import nearest_boundary_point
from droneswarm.missions.intercept import predict_capped_m, time_to_intercept
from droneswarm.missions.own_frame import FrameRule
from droneswarm.world import TargetEstimate, WorldModel


@dataclass(frozen=True)
class PursuitConfig:
    speed_mps: float = 8.0  # towards the target
    lead_s: float = 1.5  # aim this far ahead of the target when close (controller lag)
    max_predict_s: float = 4.0  # never predict further past the newest sighting
    resend_m: float = 0.5  # re-aim when the aim point moved this far (horizontal)
    resend_s: float = 2.0  # or this long after the last command (vehicle time)
    arrive_m: float = 1.5  # arrived: estimated horizontal distance within this
    fresh_s: float = 3.0  # ... on a track seen at most this long ago
    iterations: int = 5  # fixed-point iterations of the time to intercept
    search_start_m: float = 5.0  # search once this close to where a stale track points
    search_spacing_m: float = 15.0  # between the rings of the search spiral
    search_radius_m: float = 40.0  # the spiral turns back towards its centre past this
    hold_lead_s: float = 1.0  # after arrival: lead the target by its velocity times this
    hold_resend_m: float = 0.25  # ... and re-aim when the aim moved this far
    frame: FrameRule = field(default_factory=FrameRule)  # the chaser's frame in arrival

    def __post_init__(self) -> None:
        checks = {"speed_mps": self.speed_mps > 0, "lead_s": self.lead_s >= 0,
                  "max_predict_s": self.max_predict_s >= 0, "resend_m": self.resend_m > 0,
                  "resend_s": self.resend_s > 0, "arrive_m": self.arrive_m > 0,
                  "fresh_s": self.fresh_s > 0, "iterations": self.iterations >= 1,
                  "search_start_m": self.search_start_m > 0,
                  "search_spacing_m": self.search_spacing_m > 0,
                  "search_radius_m": self.search_radius_m > 0,
                  "hold_lead_s": self.hold_lead_s >= 0, "hold_resend_m": self.hold_resend_m > 0}
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise PlanningError(f"PursuitConfig: invalid {', '.join(bad)} (see its comments)")


@dataclass(frozen=True)
class Aim:
    """Where to send the chaser now. aim_m, target_now_m: (3,) world NED (aim_m at the
    flying altitude); predict_s: how far past the newest sighting aim_m is predicted."""

    aim_m: np.ndarray
    target_now_m: np.ndarray
    time_to_go_s: float
    predict_s: float
    track_age_s: float
    distance_m: float  # horizontal, the drone's estimate to target_now_m


def aim_at(target: TargetEstimate, drone_m: np.ndarray, now_us: int, fly_z_m: float,
           config: PursuitConfig) -> Aim:
    """The aim for a drone at drone_m (3,) chasing target at vehicle time now_us."""
    cfg = config
    p = np.asarray(drone_m, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise PlanningError(f"drone position must be a finite (3,), got {p.shape}")
    t_go, _ = time_to_intercept(p, target, now_us, cfg.speed_mps, fly_z_m, cfg.iterations,
                                cfg.max_predict_s)
    ahead_s = max(t_go, cfg.lead_s)
    aim_us = now_us + int(round(ahead_s * 1e6))
    q = predict_capped_m(target, aim_us, cfg.max_predict_s)
    now_m = predict_capped_m(target, now_us, cfg.max_predict_s)
    predict_s = max(0.0, min(aim_us - target.time_us, cfg.max_predict_s * 1e6) / 1e6)
    return Aim(np.array([q[0], q[1], fly_z_m]), now_m, t_go, predict_s,
               (now_us - target.time_us) / 1e6, float(np.linalg.norm(now_m[:2] - p[:2])))


def inside_fence_m(point_m: np.ndarray, fence_ned_m: np.ndarray, margin_m: float = 1.0,
                   ) -> np.ndarray:
    """(3,) point_m when it is inside the convex polygon fence_ned_m (N, 2) with its
    vertices pulled margin_m towards the centroid; else the nearest point of that inner
    polygon, at the same altitude: a target that leaves the fence is followed to its
    edge, not past it."""
    poly = np.asarray(fence_ned_m, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise PlanningError(f"fence must be (N >= 3, 2), got {poly.shape}")
    c = poly.mean(axis=0)
    inner = np.array([c + (v - c) * max(0.0, 1.0 - margin_m / max(float(np.linalg.norm(v - c)),
                                                                   1e-9))
                      for v in poly])
    p = np.asarray(point_m, dtype=float)
    a = inner
    edge = np.roll(inner, -1, axis=0) - a
    cross = edge[:, 0] * (p[1] - a[:, 1]) - edge[:, 1] * (p[0] - a[:, 0])
    if np.all(cross >= 0) or np.all(cross <= 0):
        return p.copy()
    near = nearest_boundary_point(inner, p[:2])
    return np.array([near[0], near[1], p[2]])


@dataclass(frozen=True)
class SearchGeometry:
    """A search pattern sized to a downward camera (see search_geometry)."""

    alt_m: float  # above home
    spacing_m: float  # between the rings of the spiral
    half_width_m: float  # half the footprint on the ground at alt_m, across the image
    half_height_m: float  # ... along it (the short side for a landscape image)
    outrun_radius_m: float  # out to here the rings grow faster than the target can flee


def search_geometry(hfov_deg: float, width_px: int, height_px: int, range_m: float, *,
                    speed_mps: float, target_speed_mps: float, max_alt_m: float = 120.0,
                    min_alt_m: float = 0.0, overlap: float = 0.8) -> SearchGeometry:
    """The search altitude and ring spacing for a downward pinhole camera (square pixels,
    hfov_deg across width_px) that sees objects up to range_m away.

    Altitude: the highest at which the image corners are within range_m (higher, the
    corners of the image see nothing), 5% below for the tilt of a flying drone, clipped
    to [min_alt_m, max_alt_m]. Spacing: overlap times the short side of the footprint.
    outrun_radius_m: a spiral of that spacing flown at speed_mps grows its radius at
    spacing * speed / (2 pi r); up to this radius that is faster than target_speed_mps."""
    ok = (0.0 < hfov_deg < 170.0 and width_px > 0 and height_px > 0 and range_m > 0
          and speed_mps > 0 and target_speed_mps >= 0 and 0.0 < overlap <= 1.0
          and 0.0 <= min_alt_m <= max_alt_m and max_alt_m > 0.0)
    if not ok:
        raise PlanningError(f"search_geometry: invalid camera or speeds (hfov {hfov_deg} deg, "
                            f"{width_px} x {height_px} px, range {range_m} m, speed "
                            f"{speed_mps} m/s, target {target_speed_mps} m/s, overlap "
                            f"{overlap}, altitude {min_alt_m}..{max_alt_m} m)")
    tan_w = float(np.tan(np.radians(hfov_deg) / 2.0))
    tan_h = tan_w * height_px / width_px
    alt_m = 0.95 * range_m / float(np.sqrt(1.0 + tan_w ** 2 + tan_h ** 2))
    alt_m = min(max(alt_m, min_alt_m), max_alt_m)
    half_w, half_h = alt_m * tan_w, alt_m * tan_h
    spacing_m = overlap * 2.0 * min(half_w, half_h)
    outrun_m = (spacing_m * speed_mps / (2.0 * np.pi * target_speed_mps)
                if target_speed_mps > 0 else float("inf"))
    return SearchGeometry(alt_m, spacing_m, half_w, half_h, float(outrun_m))


def spiral_m(center_m: np.ndarray, along_m: float, spacing_m: float, max_radius_m: float,
             ) -> np.ndarray:
    """(2,) the point along_m (arc length) out of center_m (2+,) on the Archimedean spiral
    r = spacing_m * theta / (2 pi), out to max_radius_m, then back along it to the centre,
    and again (never a jump: the drone follows the pattern it is sent)."""
    b = spacing_m / (2.0 * np.pi)
    full_m = max_radius_m ** 2 / (2.0 * b)  # arc length out to max_radius_m (large theta)
    s = float(np.fmod(max(along_m, 0.0), 2.0 * full_m))
    s = s if s <= full_m else 2.0 * full_m - s
    theta = np.sqrt(2.0 * s / b)
    r = min(b * theta, max_radius_m)
    c = np.asarray(center_m, dtype=float)[:2]
    return np.asarray(c + r * np.array([np.cos(theta), np.sin(theta)]))


@dataclass(frozen=True)
class PursuitStep:
    """What to do after one world model: send `aim` when `send`; `arrived` once the
    estimate says the drone is over the target (counting its frame's sigma); `searching`
    while it flies the search spiral; `holding` after arrival (see the module docstring).
    `frame_blocked`: within arrive_m by the estimate, but its frame sigma forbids arrival."""

    aim: Aim
    send: bool
    arrived: bool
    searching: bool = False
    holding: bool = False
    frame_blocked: bool = False


class Pursuit:
    """One drone chasing one target; step() per world model, in vehicle time."""

    def __init__(self, sysid: int, target_id: int, fly_z_m: float,
                 config: PursuitConfig | None = None, search_z_m: float | None = None,
                 ) -> None:
        """fly_z_m: world NED z to chase at; search_z_m: ... to search at (and chase at
        once it had to search); None: fly_z_m throughout."""
        self.sysid = sysid
        self.target_id = target_id
        self.fly_z_m = fly_z_m
        self.search_z_m = fly_z_m if search_z_m is None else search_z_m
        self.searched = False  # it had to search: it stays at search_z_m
        self.config = config or PursuitConfig()
        self._hold_config = replace(self.config, lead_s=0.0)  # the hold aims at the target
        self.sent: Aim | None = None
        self.sent_us: int | None = None
        self.n_sent = 0
        self.search_from_us: int | None = None  # vehicle time the search started
        self.search_center_m: np.ndarray | None = None
        self.arrived_us: int | None = None  # vehicle time of the first arrived step

    def step(self, world: WorldModel, now_us: int, drone_m: np.ndarray | None = None,
             frame_sigma_m: float = 0.0) -> PursuitStep | None:
        """The next step from this world model; drone_m (3,): the drone's world position
        now when fresher than the model's; frame_sigma_m: its own frame's horizontal
        1-sigma (own_frame.frame_sigma_m; 0 for a frame known exactly, inf for none: it
        never arrives). None when there is
        no estimate of the drone or of the target (nothing to act on: keep the last
        command)."""
        if not frame_sigma_m >= 0:  # inf (no frame estimate) never arrives; nan is refused
            raise PlanningError(f"frame_sigma_m must be >= 0, got {frame_sigma_m}")
        target = world.targets.get(self.target_id)
        drone = world.drones.get(self.sysid)
        if target is None or (drone is None and drone_m is None):
            return None
        cfg = self.config
        at_m = drone_m if drone_m is not None else drone.position_m  # type: ignore[union-attr]
        if self.arrived_us is not None:
            return self._hold(target, at_m, now_us)
        aim = aim_at(target, at_m, now_us, self._z_m, cfg)
        stale = aim.track_age_s > cfg.fresh_s
        if not stale:
            self.search_from_us = self.search_center_m = None
        elif self.search_from_us is None and aim.distance_m <= cfg.search_start_m:
            self.search_from_us, self.search_center_m = now_us, aim.target_now_m.copy()
        since_us, center_m = self.search_from_us, self.search_center_m
        searching = since_us is not None and center_m is not None
        if since_us is not None and center_m is not None:
            self.searched = True
            along_m = cfg.speed_mps * ((now_us - since_us) / 1e6 + cfg.lead_s)
            xy = spiral_m(center_m, along_m, cfg.search_spacing_m, cfg.search_radius_m)
            aim = replace(aim, aim_m=np.array([xy[0], xy[1], self.search_z_m]))
        close = aim.distance_m <= cfg.arrive_m and aim.track_age_s <= cfg.fresh_s
        arrived = close and cfg.frame.arrival_ok(aim.distance_m, frame_sigma_m)
        if arrived:
            self.arrived_us = now_us
        return PursuitStep(aim, self._send(aim, now_us, cfg.resend_m), arrived, searching,
                           frame_blocked=close and not arrived)

    def _hold(self, target: TargetEstimate, at_m: np.ndarray, now_us: int) -> PursuitStep:
        """After arrival: the target now (capped prediction) led by its velocity."""
        cfg, z_m = self.config, self._z_m
        aim = aim_at(target, at_m, now_us, z_m, self._hold_config)
        led = aim.target_now_m[:2] + np.asarray(target.velocity_mps, float)[:2] * cfg.hold_lead_s
        aim = replace(aim, aim_m=np.array([led[0], led[1], z_m]))
        return PursuitStep(aim, self._send(aim, now_us, cfg.hold_resend_m), True,
                           holding=True)

    @property
    def _z_m(self) -> float:
        """World NED z to fly at now: the search altitude once it had to search."""
        return self.search_z_m if self.searched else self.fly_z_m

    def _send(self, aim: Aim, now_us: int, resend_m: float) -> bool:
        return (self.sent is None or self.sent_us is None
                or float(np.linalg.norm(aim.aim_m[:2] - self.sent.aim_m[:2])) >= resend_m
                or now_us - self.sent_us >= self.config.resend_s * 1e6)

    def mark_sent(self, step: PursuitStep, now_us: int) -> None:
        """Record that step.aim was commanded at now_us."""
        self.sent, self.sent_us = step.aim, now_us
        self.n_sent += 1
