"""Scenario: everything a simulated fleet run is made of, as frozen nested dataclasses.

A scenario is a JSON file (sitl/scenarios/*.json) or a dict with the same shape. The
loader is strict: an unknown key, a wrong type or an out-of-range value raises
ScenarioError whose message starts with the field path, e.g.
"vehicles[2].camera.bias_m: wrong number of items". Missing keys take the dataclass
defaults below, so a scenario only writes what differs.

Frames: the world frame is NED metres at `origin` (droneswarm.geo.GeoOrigin). Each
vehicle's local odometry frame starts at its `start_ned_m` and is rotated by
`local_frame.yaw_offset_deg` about down; for GPS-denied vehicles that rotation is
unknown to the ground station and is what the swarm must estimate.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ConfigDict, TypeAdapter, ValidationError

from droneswarm.errors import ConfigError
from droneswarm.geo import GeoOrigin
from droneswarm.jsonfile import read_json_object

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]

SCENARIO_DIR = Path(__file__).with_name("scenarios")


class ScenarioError(ConfigError):
    """A scenario field is missing, unknown, mistyped or out of range (message names it)."""


@dataclass(frozen=True)
class Origin:
    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0  # AMSL of the ground at the world origin

    def geo(self) -> GeoOrigin:
        return GeoOrigin(self.lat_deg, self.lon_deg, self.alt_m)


@dataclass(frozen=True)
class Tag:
    id: int
    position_ned_m: Vec3


@dataclass(frozen=True)
class Target:
    """A moving ground target: constant velocity from `start_ned_m`, or a waypoint loop."""

    id: int
    start_ned_m: Vec3 = (0.0, 0.0, 0.0)
    velocity_ned_mps: Vec3 = (0.0, 0.0, 0.0)
    waypoints_ned_m: tuple[Vec3, ...] = ()  # when given: loop through them at speed_mps
    speed_mps: float = 1.0


@dataclass(frozen=True)
class Survey:
    """The area the mission planners cover; NED metres in the world frame."""

    polygon_ned_m: tuple[Vec2, ...] = ((0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0))
    altitude_m: float = 20.0  # above home
    speed_mps: float = 5.0


@dataclass(frozen=True)
class Gps:
    enabled: bool = True
    std_m: float = 0.3  # horizontal noise of GLOBAL_POSITION_INT
    loss_at_s: float | None = None  # sim time at which the fix is lost for good


@dataclass(frozen=True)
class LocalFrame:
    yaw_offset_deg: float = 0.0  # local frame = world rotated by this about down


@dataclass(frozen=True)
class Odometry:
    drift_m_per_sqrt_s: float = 0.0  # random walk of the local position estimate
    yaw_drift_deg_per_sqrt_s: float = 0.0
    noise_std_m: float = 0.02  # white noise on each LOCAL_POSITION_NED


@dataclass(frozen=True)
class Camera:
    """Downward camera. Detection std = std_*_m + std_per_m * range (per body axis)."""

    enabled: bool = True
    rate_hz: float = 5.0
    width_px: int = 640
    height_px: int = 480
    hfov_deg: float = 70.0
    range_m: float = 60.0
    std_xy_m: float = 0.05
    std_z_m: float = 0.10
    std_per_m: float = 0.004
    bias_m: Vec3 = (0.0, 0.0, 0.0)  # added to what the camera sees, in bias_frame
    bias_frame: str = "world"  # "world" (fixed offset) or "body" (miscalibrated mount, FRD)
    reported_std_m: Vec3 | None = None  # when set, reported instead of the true std
    detect_prob: float = 1.0  # probability of detecting an object in view


@dataclass(frozen=True)
class Link:
    loss_pct: float = 0.0  # each frame the vehicle sends
    uplink_loss_pct: float | None = None  # each frame it receives; None = loss_pct
    duplicate_pct: float = 0.0
    reorder_pct: float = 0.0
    delay_ms: float = 0.0
    uplink_delay_ms: float | None = None  # frames it receives; None = delay_ms
    jitter_ms: float = 0.0


@dataclass(frozen=True)
class Battery:
    capacity_mah: float = 5000.0
    drain_pct_per_min: float = 2.0  # while flying
    idle_drain_pct_per_min: float = 0.1  # armed or not, on the ground
    start_pct: float = 100.0
    land_pct: float = 3.0  # failsafe: land below this


@dataclass(frozen=True)
class Limits:
    max_speed_mps: float = 12.0
    cruise_speed_mps: float = 5.0
    max_climb_mps: float = 3.0
    max_descent_mps: float = 1.5
    max_accel_mps2: float = 4.0
    max_yaw_rate_deg_s: float = 90.0


@dataclass(frozen=True)
class Vehicle:
    sysid: int
    start_ned_m: Vec3 = (0.0, 0.0, 0.0)
    start_yaw_deg: float = 0.0
    gps: Gps = field(default_factory=Gps)
    local_frame: LocalFrame = field(default_factory=LocalFrame)
    odometry: Odometry = field(default_factory=Odometry)
    camera: Camera = field(default_factory=Camera)
    link: Link = field(default_factory=Link)
    battery: Battery = field(default_factory=Battery)
    limits: Limits = field(default_factory=Limits)


@dataclass(frozen=True)
class Scenario:
    name: str = "unnamed"
    description: str = ""
    origin: Origin = field(default_factory=Origin)
    epoch_unix_us: int = 1_767_225_600_000_000  # 2026-01-01T00:00:00Z = sim time 0
    physics_rate_hz: float = 50.0
    telemetry_rate_hz: float = 10.0
    tag_family: str = "tag36h11"
    tag_size_m: float = 0.5
    tags: tuple[Tag, ...] = ()
    targets: tuple[Target, ...] = ()
    survey: Survey = field(default_factory=Survey)
    vehicles: tuple[Vehicle, ...] = ()

    def vehicle(self, sysid: int) -> Vehicle:
        for v in self.vehicles:
            if v.sysid == sysid:
                return v
        raise KeyError(sysid)


def default_scenario_path() -> Path:
    return SCENARIO_DIR / "default.json"


def scenario_path(name: str) -> Path:
    """A bundled scenario by name ("default", "tiny")."""
    return SCENARIO_DIR / f"{name}.json"


def read_scenario_file(path: Path) -> dict[str, Any]:
    """A scenario file's JSON object, or a ScenarioError naming the file and the problem."""
    return read_json_object(path, "scenario", ScenarioError)


def load_scenario(source: str | Path | dict[str, Any]) -> Scenario:
    """Read and validate a scenario from a JSON file path or a dict."""
    data: Any = source if isinstance(source, dict) else read_scenario_file(Path(source))
    try:
        scenario = _ADAPTER.validate_json(json.dumps(data))  # JSON mode: lists are tuples
    except ValidationError as exc:
        raise ScenarioError(_explain(exc)) from None
    _validate(scenario)
    return scenario


_WHAT = {
    "unexpected_keyword_argument": "unknown key", "extra_forbidden": "unknown key",
    "missing": "required", "missing_argument": "required",
    "float_type": "expected a finite number", "float_parsing": "expected a finite number",
    "finite_number": "expected a finite number", "bool_type": "expected true or false",
    "int_type": "expected an integer", "int_from_float": "expected an integer",
    "string_type": "expected a string", "dataclass_type": "expected an object",
    "dataclass_exact_type": "expected an object", "dict_type": "expected an object",
    "tuple_type": "expected a list", "list_type": "expected a list",
    "too_short": "wrong number of items", "too_long": "wrong number of items",
}


def _explain(exc: ValidationError) -> str:
    """pydantic's first error as one line naming the field: `vehicles[2].camera: ...`."""
    err = exc.errors()[0]
    loc = list(err["loc"])
    what = _WHAT.get(err["type"], str(err["msg"]).removeprefix("Value error, "))
    if len(loc) > 1 and isinstance(loc[-1], int) and what == "required":
        loc, what = loc[:-1], "wrong number of items"  # a short fixed-size tuple
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    got = err.get("input")
    shown = "" if isinstance(got, dict | list) or what in ("required", "unknown key") \
        else f", got {got!r}"
    return f"{path or 'scenario'}: {what}{shown}"


# strict types (no "1" for 1.0, no true for 1), no NaN, no unknown keys; lists as tuples
_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
for _cls in (Origin, Tag, Target, Survey, Gps, LocalFrame, Odometry, Camera, Link, Battery,
             Limits, Vehicle, Scenario):
    setattr(_cls, "__pydantic_config__", _STRICT)  # noqa: B010 (pydantic reads it)
_ADAPTER: TypeAdapter[Scenario] = TypeAdapter(Scenario)

# --- semantic checks --------------------------------------------------------------------


def _check(ok: bool, path: str, msg: str) -> None:
    if not ok:
        raise ScenarioError(f"{path}: {msg}")


def _validate(s: Scenario) -> None:
    _check(-90.0 <= s.origin.lat_deg <= 90.0, "origin.lat_deg", "must be in [-90, 90]")
    _check(-180.0 <= s.origin.lon_deg <= 180.0, "origin.lon_deg", "must be in [-180, 180]")
    _check(s.epoch_unix_us > 0, "epoch_unix_us", "must be positive")
    _check(10.0 <= s.physics_rate_hz <= 1000.0, "physics_rate_hz", "must be in [10, 1000]")
    _check(
        0.0 < s.telemetry_rate_hz <= s.physics_rate_hz,
        "telemetry_rate_hz",
        "must be positive and at most physics_rate_hz",
    )
    _check(s.tag_family == "tag36h11", "tag_family", "only 'tag36h11' is supported")
    _check(s.tag_size_m > 0.0, "tag_size_m", "must be positive")
    seen: set[int] = set()
    for i, t in enumerate(s.tags):
        _check(0 <= t.id <= 586, f"tags[{i}].id", "must be a tag36h11 id in [0, 586]")
        _check(t.id not in seen, f"tags[{i}].id", f"duplicate tag id {t.id}")
        seen.add(t.id)
    seen = set()
    for i, g in enumerate(s.targets):
        _check(0 <= g.id <= 255, f"targets[{i}].id", "must be in [0, 255]")
        _check(g.id not in seen, f"targets[{i}].id", f"duplicate target id {g.id}")
        seen.add(g.id)
        _check(g.speed_mps > 0.0, f"targets[{i}].speed_mps", "must be positive")
        _check(
            len(g.waypoints_ned_m) != 1, f"targets[{i}].waypoints_ned_m", "needs 0 or >= 2 points"
        )
    _check(len(s.survey.polygon_ned_m) >= 3, "survey.polygon_ned_m", "needs at least 3 points")
    _check(s.survey.altitude_m > 0.0, "survey.altitude_m", "must be positive")
    _check(s.survey.speed_mps > 0.0, "survey.speed_mps", "must be positive")
    _check(len(s.vehicles) >= 1, "vehicles", "needs at least one vehicle")
    seen = set()
    for i, v in enumerate(s.vehicles):
        _validate_vehicle(v, f"vehicles[{i}]")
        _check(v.sysid not in seen, f"vehicles[{i}].sysid", f"duplicate sysid {v.sysid}")
        seen.add(v.sysid)


def _pct(value: float | None, path: str) -> None:
    if value is not None:
        _check(0.0 <= value <= 100.0, path, "must be a percentage in [0, 100]")


def _validate_vehicle(v: Vehicle, p: str) -> None:
    _check(1 <= v.sysid <= 250, f"{p}.sysid", "must be in [1, 250]")
    _check(v.gps.std_m >= 0.0, f"{p}.gps.std_m", "must be >= 0")
    if v.gps.loss_at_s is not None:
        _check(v.gps.loss_at_s >= 0.0, f"{p}.gps.loss_at_s", "must be >= 0")
    o = v.odometry
    for name in ("drift_m_per_sqrt_s", "yaw_drift_deg_per_sqrt_s", "noise_std_m"):
        _check(getattr(o, name) >= 0.0, f"{p}.odometry.{name}", "must be >= 0")
    c = v.camera
    _check(0.0 < c.rate_hz <= 100.0, f"{p}.camera.rate_hz", "must be in (0, 100]")
    _check(c.width_px > 0 and c.height_px > 0, f"{p}.camera.width_px", "image size must be > 0")
    _check(0.0 < c.hfov_deg < 170.0, f"{p}.camera.hfov_deg", "must be in (0, 170)")
    _check(c.range_m > 0.0, f"{p}.camera.range_m", "must be positive")
    for name in ("std_xy_m", "std_z_m", "std_per_m"):
        _check(getattr(c, name) >= 0.0, f"{p}.camera.{name}", "must be >= 0")
    _check(
        c.bias_frame in ("world", "body"),
        f"{p}.camera.bias_frame",
        f"must be 'world' or 'body', got {c.bias_frame!r}",
    )
    if c.reported_std_m is not None:
        _check(all(x > 0 for x in c.reported_std_m), f"{p}.camera.reported_std_m", "must be > 0")
    _check(0.0 <= c.detect_prob <= 1.0, f"{p}.camera.detect_prob", "must be in [0, 1]")
    lk = v.link
    _pct(lk.loss_pct, f"{p}.link.loss_pct")
    _pct(lk.uplink_loss_pct, f"{p}.link.uplink_loss_pct")
    _pct(lk.duplicate_pct, f"{p}.link.duplicate_pct")
    _pct(lk.reorder_pct, f"{p}.link.reorder_pct")
    _check(lk.delay_ms >= 0.0, f"{p}.link.delay_ms", "must be >= 0")
    if lk.uplink_delay_ms is not None:
        _check(lk.uplink_delay_ms >= 0.0, f"{p}.link.uplink_delay_ms", "must be >= 0")
    _check(lk.jitter_ms >= 0.0, f"{p}.link.jitter_ms", "must be >= 0")
    b = v.battery
    _check(b.capacity_mah > 0.0, f"{p}.battery.capacity_mah", "must be positive")
    _pct(b.start_pct, f"{p}.battery.start_pct")
    _pct(b.land_pct, f"{p}.battery.land_pct")
    for name in ("drain_pct_per_min", "idle_drain_pct_per_min"):
        _check(getattr(b, name) >= 0.0, f"{p}.battery.{name}", "must be >= 0")
    lim = v.limits
    for f in dataclasses.fields(lim):
        _check(getattr(lim, f.name) > 0.0, f"{p}.limits.{f.name}", "must be positive")
    _check(
        lim.cruise_speed_mps <= lim.max_speed_mps,
        f"{p}.limits.cruise_speed_mps",
        "must be <= max_speed_mps",
    )
