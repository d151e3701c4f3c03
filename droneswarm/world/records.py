"""DroneRecord: everything the supervisor has heard from one drone, in arrival order.

One record per vehicle, fed with the adapter's typed events (synchronously, from the
drone's ingest task). It accumulates what the world model is a function of: the local
map (keyframes, odometry, tag observations), every Observation, and GPS/odometry pairs
that fix the drone's frame when it has GPS. `inputs()` hands an immutable copy to the
world builder, which may run in a worker thread while ingest goes on. Taking it is O(1)
per drone (the lists are only ever appended to, so a view is a list and a length), which
is what lets the supervisor cut a version for every drone every few hundred ms.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.mapping import LocalMap, MappingConfig, Submap
from droneswarm.mapping.local_map import LocalMapView
from droneswarm.mavlink.events import (
    BatteryEvent,
    Event,
    GlobalPositionEvent,
    LinkEvent,
    MissionProgressEvent,
    ModeEvent,
    Observation,
    PoseEvent,
    SecurityEvent,
)

_GPS_PAIR_MAX_DT_US = 150_000  # a GPS fix pairs with the odometry sample this close in time
_TRACK_EVERY_US = 250_000  # trajectory kept at 4 Hz for plots and TUM export


@dataclass(frozen=True)
class DroneInputs:
    """An immutable copy of one drone's contributions, for the world builder.

    Taking it costs O(1) per drone on the event loop: the local map is a frozen view
    whose Submap is built (and validated) on first use, in the world builder's worker.
    """

    sysid: int
    local_map: LocalMapView
    observations_list: list[Observation]  # append-only; the first n_observations count
    n_observations: int
    gps_list: list[np.ndarray]  # append-only; the first n_gps count
    n_gps: int
    last_position_local_m: np.ndarray  # (3,)
    last_yaw_rad: float
    last_time_us: int
    status: DroneStatus
    n_events: int = 0  # events the record had folded when this copy was taken

    @cached_property
    def observations(self) -> tuple[Observation, ...]:
        """Every observation of this copy, in arrival (= seq) order."""
        return tuple(self.observations_list[: self.n_observations])

    def observations_since(self, start: int) -> list[Observation]:
        """Observations [start, n_observations) of this copy (the new ones of a version)."""
        return self.observations_list[start : self.n_observations]

    @cached_property
    def gps_offsets_m(self) -> np.ndarray:
        """(K, 3) world NED minus local NED of the paired GPS / odometry samples."""
        return np.array(self.gps_list[: self.n_gps], dtype=float).reshape(-1, 3)

    @cached_property
    def submap(self) -> Submap:
        """The drone's submap at the view's version (MappingError if nothing mapped yet)."""
        return self.local_map.submap()

    @property
    def mapped(self) -> bool:
        return self.local_map.version > 0


@dataclass(frozen=True, slots=True)
class Counted:
    """An event a record only counts (attitude, GPS status, status text, a raw detection),
    as a replay from recorded inputs feeds it (droneswarm.logs.inputcodec)."""


COUNTED = Counted()


@dataclass(frozen=True)
class DroneStatus:
    """What the live table shows and the world model reports beside the estimate."""

    mode: str = "UNKNOWN"
    armed: bool = False
    battery_pct: float = float("nan")
    link_ok: bool = True
    mission_current: int = 0
    mission_total: int = 0
    mission_reached: int = -1
    detections: int = 0
    security: tuple[tuple[str, int], ...] = ()  # (reason, count) sorted by reason


@dataclass
class DroneRecord:
    sysid: int
    mapping_config: MappingConfig
    origin: GeoOrigin | None = None
    local_map: LocalMap = field(init=False)
    observations: list[Observation] = field(default_factory=list)
    gps_offsets_m: list[np.ndarray] = field(default_factory=list)
    track_local: list[tuple[int, np.ndarray]] = field(default_factory=list)
    last_pose: PoseEvent | None = None
    status: DroneStatus = field(default_factory=DroneStatus)
    link_events: list[LinkEvent] = field(default_factory=list)
    n_events: int = 0  # events folded (the supervisor counts them, bad ones included)

    def __post_init__(self) -> None:
        self.local_map = LocalMap(self.sysid, self.mapping_config)

    def on_event(self, ev: Event | Counted) -> None:
        """Fold one adapter event into the record."""
        self.n_events += 1
        if isinstance(ev, PoseEvent):
            self.last_pose = ev
            self.local_map.add_odometry(ev.time_us, ev.position_ned_m, ev.yaw_rad)
            if not self.track_local or ev.time_us - self.track_local[-1][0] >= _TRACK_EVERY_US:
                self.track_local.append((ev.time_us, np.array(ev.position_ned_m, dtype=float)))
        elif isinstance(ev, Observation):
            self.observations.append(ev)
            if ev.kind == "tag":
                self.local_map.add_observation(
                    ev.time_us, ev.object_id, ev.position_local_m, ev.cov_m2
                )
            self.status = replace(self.status, detections=self.status.detections + 1)
        elif isinstance(ev, GlobalPositionEvent):
            pose = self.last_pose
            if (
                self.origin is not None
                and pose is not None
                and abs(ev.time_us - pose.time_us) <= _GPS_PAIR_MAX_DT_US
            ):
                world = self.origin.to_ned(ev.lat_deg, ev.lon_deg, ev.alt_m)
                self.gps_offsets_m.append(world - pose.position_ned_m)
        elif isinstance(ev, ModeEvent):
            self.status = replace(self.status, mode=ev.mode, armed=ev.armed)
        elif isinstance(ev, BatteryEvent):
            self.status = replace(self.status, battery_pct=ev.remaining_pct)
        elif isinstance(ev, LinkEvent):
            self.link_events.append(ev)
            self.status = replace(self.status, link_ok=ev.up)
        elif isinstance(ev, SecurityEvent):  # counts are running totals: the latest wins
            counts = dict(self.status.security)
            counts[ev.reason] = max(ev.count, counts.get(ev.reason, 0))
            self.status = replace(self.status, security=tuple(sorted(counts.items())))
        elif isinstance(ev, MissionProgressEvent):
            reached = ev.reached_seq if ev.reached_seq is not None else self.status.mission_reached
            self.status = replace(
                self.status, mission_current=ev.current_seq, mission_total=ev.total,
                mission_reached=reached,
            )

    def inputs(self) -> DroneInputs:
        pose = self.last_pose
        return DroneInputs(
            sysid=self.sysid,
            local_map=self.local_map.view(),
            observations_list=self.observations, n_observations=len(self.observations),
            gps_list=self.gps_offsets_m, n_gps=len(self.gps_offsets_m),
            last_position_local_m=(
                np.array(pose.position_ned_m, dtype=float) if pose else np.zeros(3)
            ),
            last_yaw_rad=pose.yaw_rad if pose else 0.0,
            last_time_us=pose.time_us if pose else 0,
            status=self.status,
            n_events=self.n_events,
        )

    def trajectory_local(self) -> tuple[np.ndarray, np.ndarray]:
        """(times_us (N,), positions local NED (N, 3))."""
        if not self.track_local:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        t = np.array([t for t, _ in self.track_local], dtype=np.int64)
        p = np.array([p for _, p in self.track_local])
        return t, p
