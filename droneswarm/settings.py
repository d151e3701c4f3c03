"""SwarmSettings: the whole configuration tree of a run, one section per library.

Every field has a default; `droneswarm fly --set fusion.gate_confidence=0.99` or a JSON
file (`--config`) changes fields by name (droneswarm.config), and the effective tree is
saved in each run's MCAP log so `droneswarm replay` runs with exactly the same settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from droneswarm.fusion import FusionConfig
from droneswarm.mapping import MappingConfig
from droneswarm.mavlink.adapter import AdapterConfig
from droneswarm.missions import RevisitConfig, SurveyConfig
from droneswarm.worldbuild import WorldBuildConfig


@dataclass(frozen=True)
class SupervisorConfig:
    """How the supervisor runs: cadence of world builds, queues, timeouts."""

    world_interval_s: float = 1.0  # a new world model at most this often
    discover_timeout_s: float = 15.0  # wait for every expected drone's first HEARTBEAT
    event_queue_size: int = 500_000  # per drone; overflow is counted, never silent
    worker: str = "thread"  # "thread" or "process" (experimental) for the world builds
    pose_log_interval_us: int = 200_000  # decoded pose channels at 5 Hz


@dataclass(frozen=True)
class SimSettings:
    """The bundled sitl fleet (`droneswarm fly --sim N`)."""

    speedup: float = 10.0
    seed: int = 0
    base_port: int = 14540
    camera_mode: str = "geometric"


@dataclass(frozen=True)
class FlySettings:
    """The main job: survey, fuse and merge, re-plan a revisit, fly it."""

    revisit: bool = True
    mission_timeout_s: float = 900.0  # per phase, in wall seconds
    upload_timeout_s: float = 30.0
    min_separation_m: float = 3.0
    separation: str = "timed"  # "paths" (space only) or "timed" (all drones start together)
    min_alt_m: float = 2.0
    max_alt_m: float = 120.0
    geofence_margin_m: float = 30.0  # fence = survey polygon grown by this
    takeoff_grace_s: float = 5.0  # a drone still on the ground this long after start is skipped
    link_lost_replan_s: float = 10.0  # a drone silent this long gets its region re-planned


@dataclass(frozen=True)
class SwarmSettings:
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    world: WorldBuildConfig = field(default_factory=WorldBuildConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    adapter: AdapterConfig = field(default_factory=AdapterConfig)
    survey: SurveyConfig = field(
        default_factory=lambda: SurveyConfig(alt_m=20.0, speed_mps=6.0, alt_step_m=4.0)
    )
    revisit: RevisitConfig = field(default_factory=RevisitConfig)
    sim: SimSettings = field(default_factory=SimSettings)
    fly: FlySettings = field(default_factory=FlySettings)
