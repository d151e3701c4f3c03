"""The shipped Foxglove layout names only panels it configures, and only topics, frames and
fields that droneswarm's logs have."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from logs_fixtures import write_full_log

from droneswarm.logs import FlightLog
from droneswarm.logs.schemas import DRONESWARM_SCHEMAS, FOXGLOVE_LAYOUT, WORLD_FRAME

_TOPICS = re.compile(r"^(/swarm/(world|landmarks|targets|posegraph)|/events|"
                     r"/drone/\d+/(fix|pose|tf|truth|detections|mission|mission_map))$")


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"first", "second", "direction"}, node
    return _leaves(node["first"]) + _leaves(node["second"])


def _layout() -> dict[str, Any]:
    return json.loads(FOXGLOVE_LAYOUT.read_text())


def test_every_panel_in_the_tree_is_configured_and_the_kinds_are_there() -> None:
    lay = _layout()
    leaves = _leaves(lay["layout"])
    assert sorted(leaves) == sorted(lay["configById"])
    kinds = {p.split("!")[0] for p in leaves}
    assert kinds == {"map", "3D", "Plot", "RosOut"}
    assert lay["configById"]["3D!droneswarm"]["followTf"] == WORLD_FRAME
    assert lay["configById"]["RosOut!events"]["topicToRender"] == "/events"


def test_every_topic_and_field_is_one_the_logs_have(tmp_path: Path) -> None:
    lay = _layout()
    topics: set[str] = set()
    fields: list[tuple[str, str]] = []
    for pid, cfg in lay["configById"].items():
        if pid.startswith("map!"):
            topics |= set(cfg["topicColors"]) | {cfg["followTopic"]}
        elif pid.startswith("3D!"):
            topics |= set(cfg["topics"])
        elif pid.startswith("Plot!"):
            for p in cfg["paths"]:
                topic, _, rest = p["value"].partition(".")
                topics.add(topic)
                fields.append((topic, rest))
        elif pid.startswith("RosOut!"):
            topics.add(cfg["topicToRender"])
    bad = sorted(t for t in topics if not _TOPICS.match(t))
    assert bad == []
    world = DRONESWARM_SCHEMAS["droneswarm.WorldModel"]["properties"]
    for topic, path in fields:
        assert topic == "/swarm/world"
        head = path.split("[")[0].split(".")[0]
        assert head in world, path
        if head in ("drones", "landmarks"):
            item = world[head]["items"]["properties"]
            assert path.rsplit(".", 1)[1] in item, path
            assert all(f in item for f in re.findall(r"\{(\w+)==", path)), path
    log_path = tmp_path / "f.mcap"
    write_full_log(log_path)
    with FlightLog(log_path) as log:  # the ones a recorded log has, in their schemas
        have = {c.topic: c.schema_name for c in log.channels()}
    for t in topics & set(have):
        if t.endswith("/fix"):
            assert have[t] == "foxglove.LocationFix"
        if t in ("/swarm/landmarks", "/swarm/targets", "/swarm/posegraph"):
            assert have[t] == "foxglove.SceneUpdate"
    assert {"/drone/1/fix", "/swarm/landmarks", "/events", "/swarm/world"} <= set(have)
