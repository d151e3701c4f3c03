"""Typed config: overrides by dotted name, unknown keys named, types coerced or refused."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from droneswarm.config import apply_overrides, as_dict, from_dict, load_config_file
from droneswarm.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class Inner:
    gate_confidence: float = 0.997
    enabled: bool = True
    limits: tuple[float, ...] = (1.0, 2.0)


@dataclasses.dataclass(frozen=True)
class Outer:
    fusion: Inner = dataclasses.field(default_factory=Inner)
    speedup: int = 10
    name: str | None = None


def test_override_nested_field() -> None:
    cfg = apply_overrides(Outer(), ["fusion.gate_confidence=0.99", "speedup=20", "name=x"])
    assert cfg.fusion.gate_confidence == 0.99 and cfg.speedup == 20 and cfg.name == "x"
    assert Outer().fusion.gate_confidence == 0.997  # the default is untouched


def test_unknown_key_is_named() -> None:
    with pytest.raises(ConfigError, match="gate_confidense"):
        apply_overrides(Outer(), ["fusion.gate_confidense=0.99"])
    with pytest.raises(ConfigError, match="fuson"):
        from_dict(Outer, {"fuson": {}})


def test_wrong_types_refused() -> None:
    with pytest.raises(ConfigError, match="speedup"):
        apply_overrides(Outer(), ["speedup=fast"])
    with pytest.raises(ConfigError, match="speedup"):
        apply_overrides(Outer(), ["speedup=1.5"])
    with pytest.raises(ConfigError, match="enabled"):
        apply_overrides(Outer(), ["fusion.enabled=maybe"])
    with pytest.raises(ConfigError, match="key.path=value"):
        apply_overrides(Outer(), ["speedup"])


def test_file_round_trip(tmp_path: Path) -> None:
    cfg = apply_overrides(Outer(), ["fusion.limits=[3, 4]"])
    p = tmp_path / "c.json"
    p.write_text(json.dumps(as_dict(cfg)))
    assert load_config_file(Outer, p) == cfg
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_config_file(Outer, p)
