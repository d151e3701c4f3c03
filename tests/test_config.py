"""SwarmSettings: overrides by dotted name, unknown keys named, types coerced or refused,
the effective tree round-trips, and logs of other versions load leniently."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.errors import ConfigError
from droneswarm.settings import SwarmSettings, settings_from


def test_override_nested_field() -> None:
    cfg = SwarmSettings().override(["fusion.gate_confidence=0.99", "sim.speedup=20",
                                    "fly.on_exit=land"])
    assert cfg.fusion.gate_confidence == 0.99 and cfg.sim.speedup == 20.0
    assert cfg.fly.on_exit == "land"
    assert SwarmSettings().fusion.gate_confidence != 0.99  # the default is untouched


def test_unknown_key_is_named_with_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="gate_confidense") as err:
        SwarmSettings().override(["fusion.gate_confidense=0.99"])
    assert "gate_confidence" in str(err.value)  # the fix is in the message
    with pytest.raises(ConfigError, match="fuson"):
        SwarmSettings.from_dict({"fuson": {}})
    with pytest.raises(ConfigError, match="fusion.zzz"):
        SwarmSettings.from_dict({"fusion": {"zzz": 1}})


def test_wrong_types_and_ranges_refused() -> None:
    for bad, name in [("sim.seed=fast", "sim.seed"), ("sim.seed=1.5", "sim.seed"),
                      ("fly.revisit=maybe", "fly.revisit"), ("sim.speedup=-1", "speedup"),
                      ("fly.on_exit=explode", "on_exit"), ("fusion=1", "fusion"),
                      ("sim.speedup.x=1", "sim.speedup")]:
        with pytest.raises(ConfigError, match=name):
            SwarmSettings().override([bad])
    with pytest.raises(ConfigError, match="section.field=value"):
        SwarmSettings().override(["speedup"])


def test_file_round_trip_and_bad_files(tmp_path: Path) -> None:
    cfg = SwarmSettings().override(["sim.push_to=[\"127.0.0.1:14550\"]", "sim.seed=3"])
    p = tmp_path / "c.json"
    p.write_text(json.dumps(cfg.as_dict()))
    assert SwarmSettings.load(p) == cfg
    assert settings_from(p, ["sim.seed=4"]).sim.seed == 4
    p.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        SwarmSettings.load(p)
    p.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="JSON object"):
        SwarmSettings.load(p)
    with pytest.raises(ConfigError, match="does not exist"):
        SwarmSettings.load(tmp_path / "missing.json")
    with pytest.raises(ConfigError, match="config file"):
        SwarmSettings.load(tmp_path)  # a folder


def test_lenient_load_reports_keys_of_other_versions() -> None:
    data = SwarmSettings().as_dict()
    data["dialect"] = "ardupilotmega"
    data["fusion"]["old_knob"] = 3
    data["supervisor"]["worker"] = "process"
    s, ignored = SwarmSettings.from_dict_lenient(data)
    assert s == SwarmSettings()
    assert sorted(ignored) == ["dialect", "fusion.old_knob", "supervisor.worker"]
    with pytest.raises(ConfigError, match="sim.seed"):
        SwarmSettings.from_dict_lenient({"sim": {"seed": "x"}})  # known keys still checked


@settings(max_examples=60, derandomize=True, deadline=None)
@given(seed=st.integers(0, 2**31), speedup=st.floats(0.01, 1e4), revisit=st.booleans())
def test_as_dict_round_trips_bit_for_bit(seed: int, speedup: float, revisit: bool) -> None:
    cfg = SwarmSettings().override([f"sim.seed={seed}", f"sim.speedup={speedup!r}",
                                    f"fly.revisit={json.dumps(revisit)}"])
    again = SwarmSettings.from_dict(json.loads(json.dumps(cfg.as_dict())))
    assert again == cfg and again.as_dict() == cfg.as_dict()
    assert again.sim.speedup == speedup
