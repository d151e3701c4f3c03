"""SwarmSettings: the one configuration system of droneswarm, typed and declarative.

The tree has one section per library (each a frozen dataclass declared beside the code
it configures, with its own range checks) and is validated by pydantic v2: a JSON file
(`--config FILE`) or `--set section.field=value` changes fields by name; an unknown
section or field, or a value of the wrong type, is a ConfigError naming it (and the
known names). `as_dict()` is the effective tree as plain JSON, in declaration order, so a
run folder's config.json and a log's metadata hold exactly what flew, and
`SwarmSettings.from_dict(as_dict())` gives the same settings back (replay relies on it).

    settings = SwarmSettings.load(Path("my.json")).override(["fusion.gate_confidence=0.99"])
    settings.fusion.gate_confidence                       # 0.99
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from droneswarm.errors import ConfigError
from droneswarm.fusion import FusionConfig
from droneswarm.jsonfile import read_json_object
from droneswarm.mapping import MappingConfig
from droneswarm.mavlink.adapter import AdapterConfig
from droneswarm.missions import RevisitConfig, SurveyConfig
from droneswarm.swarm.actions import ON_EXIT_CHOICES
from droneswarm.swarm.signing import SigningSettings
from droneswarm.swarm.supervisor import SupervisorConfig
from droneswarm.world.build import BuildSettings, WorldBuildConfig


@dataclass(frozen=True)
class SimSettings:
    """The bundled sitl fleet (`droneswarm fly --sim N`)."""

    speedup: float = 10.0
    seed: int = 0
    base_port: int = 0  # vehicle i listens on base_port + i; 0: free ports picked by the OS
    camera_mode: str = "geometric"
    push_to: tuple[str, ...] = ()  # "HOST:PORT" every vehicle also sends to (e.g. QGC's 14550)

    def __post_init__(self) -> None:
        if not self.speedup > 0:
            raise ConfigError(f"sim.speedup must be > 0, got {self.speedup}")
        if not 0 <= self.base_port <= 65535 - 255:
            raise ConfigError(f"sim.base_port must be 0 or a port <= 65280, got {self.base_port}")


@dataclass(frozen=True)
class FlySettings:
    """The main job: survey, fuse and merge, re-plan a revisit, fly it."""

    revisit: bool = True
    mission_timeout_s: float = 900.0  # per phase, in wall seconds
    upload_timeout_s: float = 30.0
    ready_timeout_s: float = 120.0  # pose, home and GPS from every drone (real EKFs take ~40 s)
    min_separation_m: float = 3.0
    separation: str = "timed"  # "paths" (space only) or "timed" (all drones start together)
    min_alt_m: float = 2.0
    max_alt_m: float = 120.0
    geofence_margin_m: float = 30.0  # fence = survey polygon grown by this
    takeoff_grace_s: float = 5.0  # a drone still on the ground this long after start is skipped
    link_lost_replan_s: float = 10.0  # a drone silent this long gets its region re-planned
    on_exit: str = "rtl"  # what the vehicles are told when a flight is interrupted

    def __post_init__(self) -> None:
        if self.on_exit not in ON_EXIT_CHOICES:
            raise ConfigError(f"fly.on_exit must be one of {list(ON_EXIT_CHOICES)}, "
                              f"got {self.on_exit!r}")
        if self.separation not in ("paths", "timed"):
            raise ConfigError(f"fly.separation must be 'paths' or 'timed', got "
                              f"{self.separation!r}")



class SwarmSettings(BaseModel):
    """The whole configuration tree of a run (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    supervisor: SupervisorConfig = Field(default_factory=SupervisorConfig)
    world: WorldBuildConfig = Field(default_factory=WorldBuildConfig)
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    mapping: MappingConfig = Field(default_factory=MappingConfig)
    adapter: AdapterConfig = Field(default_factory=AdapterConfig)
    survey: SurveyConfig = Field(
        default_factory=lambda: SurveyConfig(alt_m=20.0, speed_mps=6.0, alt_step_m=4.0)
    )
    revisit: RevisitConfig = Field(default_factory=RevisitConfig)
    sim: SimSettings = Field(default_factory=SimSettings)
    fly: FlySettings = Field(default_factory=FlySettings)
    signing: SigningSettings = Field(default_factory=SigningSettings)

    # ---- reading ----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SwarmSettings:
        """Validate a (possibly partial) tree; ConfigError names every wrong field."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"settings: expected a JSON object, got {type(data).__name__}")
        try:
            return cls.model_validate(dict(data))
        except ValidationError as exc:
            raise ConfigError(_explain(exc)) from None

    @classmethod
    def from_dict_lenient(cls, data: Mapping[str, Any]) -> tuple[SwarmSettings, list[str]]:
        """Like from_dict, but keys this version does not know (a log written by another
        version of droneswarm) are dropped and returned, by dotted name, for reporting."""
        ignored: list[str] = []
        known = cls().as_dict()

        def prune(d: Mapping[str, Any], ref: Mapping[str, Any], path: str) -> dict[str, Any]:
            out: dict[str, Any] = {}
            for k, v in d.items():
                name = f"{path}{k}"
                if k not in ref:
                    ignored.append(name)
                elif isinstance(ref[k], dict) and isinstance(v, Mapping):
                    out[k] = prune(v, ref[k], f"{name}.")
                else:
                    out[k] = v
            return out

        if not isinstance(data, Mapping):
            raise ConfigError(f"settings: expected a JSON object, got {type(data).__name__}")
        return cls.from_dict(prune(data, known, "")), ignored

    @classmethod
    def load(cls, path: Path) -> SwarmSettings:
        """Read a JSON configuration file (unknown keys refused, by name)."""
        data = read_json_object(Path(path), "config")
        try:
            return cls.from_dict(data)
        except ConfigError as exc:
            raise ConfigError(f"config file {path}: {exc}") from None

    # ---- changing ---------------------------------------------------------------------
    def override(self, assignments: Iterable[str]) -> SwarmSettings:
        """Apply `section.field=value` strings in order (values parse as JSON when they
        can, else as text)."""
        tree = self.as_dict()
        for item in assignments:
            key, sep, raw = item.partition("=")
            key = key.strip()
            if not sep or not key:
                raise ConfigError(f"--set expects section.field=value, got {item!r}")
            try:
                value: Any = json.loads(raw)
            except json.JSONDecodeError:
                value = raw
            _assign(tree, key, value)
        return SwarmSettings.from_dict(tree)

    def replace(self, **sections: Any) -> SwarmSettings:
        """A copy with whole sections replaced (validated like everything else)."""
        try:
            return SwarmSettings(**{**dict(self), **sections})
        except ValidationError as exc:
            raise ConfigError(_explain(exc)) from None

    # ---- writing ----------------------------------------------------------------------
    def as_dict(self) -> dict[str, Any]:
        """The tree as plain JSON-able data, in declaration order."""
        return self.model_dump(mode="json")

    @property
    def build(self) -> BuildSettings:
        """The sections the world build reads (world, fusion, mapping)."""
        return BuildSettings(self.world, self.fusion, self.mapping)


def _assign(tree: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node: Any = tree
    for depth, part in enumerate(parts):
        if not isinstance(node, dict):
            where = ".".join(parts[:depth])
            raise ConfigError(f"--set {dotted}: {where} is a value, not a section")
        if part not in node:
            where = ".".join(parts[:depth]) or "settings"
            raise ConfigError(f"unknown configuration key {dotted!r}: {where} has no {part!r}; "
                              f"known: {sorted(node)}")
        if depth == len(parts) - 1:
            if isinstance(node[part], dict):
                raise ConfigError(f"--set {dotted}: a whole section; set one of its fields "
                                  f"({sorted(node[part])})")
            node[part] = value
        else:
            node = node[part]


def _explain(exc: ValidationError) -> str:
    """pydantic's errors as one line: `fusion.gate_confidence: <why> (got 'abc')`."""
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        if err["type"] in ("unexpected_keyword_argument", "extra_forbidden"):
            parts.append(f"unknown key {loc!r}")
            continue
        msg = str(err["msg"]).removeprefix("Value error, ")
        got = err.get("input")
        shown = "" if isinstance(got, dict) or got is None else f" (got {got!r})"
        parts.append(f"{loc}: {msg}{shown}" if loc else f"{msg}{shown}")
    return "; ".join(parts)


def settings_from(config_file: Path | None, overrides: Iterable[str]) -> SwarmSettings:
    """The settings a command runs with: defaults, then the file, then each --set."""
    settings = SwarmSettings.load(config_file) if config_file is not None else SwarmSettings()
    return settings.override(overrides)
