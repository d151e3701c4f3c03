"""The flight log layout: topics, encodings, format version, and every schema it embeds.

Layout of a droneswarm MCAP log (format version 1):

| topic | encoding / schema | what |
| --- | --- | --- |
| `/mavlink/raw/<rx|tx>/<link>` | `mavlink-raw`, no schema | the bytes as received / sent |
| `/drone/<sysid>/fix` | json / foxglove.LocationFix | GPS position (Map panel) |
| `/drone/<sysid>/pose` | json / foxglove.PoseInFrame | pose in `world` or `drone<sysid>_local` |
| `/drone/<sysid>/tf` | json / foxglove.FrameTransform | `world` -> `drone<sysid>_local` |
| `/drone/<sysid>/truth` | json / foxglove.PoseInFrame | the simulator's true pose, `world` |
| `/drone/<sysid>/detections` | json / droneswarm.Observation | observations, exact floats |
| `/drone/<sysid>/mission` | json / droneswarm.Mission | mission items as uploaded |
| `/drone/<sysid>/mission_map` | json / foxglove.GeoJSON | the mission path on the Map panel |
| `/swarm/world` | json / droneswarm.WorldModel | the world model, exact floats (replay checks) |
| `/swarm/landmarks`, `/swarm/targets` | json / foxglove.SceneUpdate | 2-sigma ellipsoids, labels |
| `/swarm/posegraph` | json / foxglove.SceneUpdate | pose-graph nodes and edges as lines |
| `/events` | json / foxglove.Log | link lost, outlier rejected, quarantine, upload, security |
| `/swarm/security` | json / droneswarm.Json | each SecurityEvent: sysid, reason, count, link |
| `/swarm/merge` | json / droneswarm.MergeResult | each pose-graph merge: input key, result |
| `/swarm/inputs` | json / droneswarm.WorldInputs | each version's newly folded events per drone |

One clock: every message's log_time is receipt time, Unix ns (the link's time: the wall
clock live, the recorded time on replay); a vehicle's or simulator's own time, where a
message has one (detections, world models), is its publish_time and in the message.

Raw channels (`mavlink-raw`): each message's data is exactly the bytes the transport
received or sent; log_time = publish_time = the link's time in ns (time_us * 1000);
sequence = the writer's running message counter (mod 2^32); channel metadata `link` (the
link URL) and
`direction` ("rx" / "tx"). JSON channels carry UTF-8 JSON whose floats are Python's
shortest round-trip repr (bit-exact on reading back); non-finite floats are the strings
"NaN", "Infinity", "-Infinity". Metadata records: `droneswarm` (format_version and
versions of droneswarm, pymavlink, numpy, gtsam, mcap), `config` (effective config as
JSON under key "json"); attachments: `config.json`, `scenario.json`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from droneswarm.logs.foxglove_schemas import FOXGLOVE_SCHEMAS

FOXGLOVE_LAYOUT = Path(__file__).with_name("foxglove_layout.json")
"""A Foxglove layout for these logs (Map, 3D in `world`, link health and rejection plots,
the event log): Foxglove's Layout menu -> Import from file."""
FORMAT_VERSION = 1
ENCODING_JSON = "json"
ENCODING_RAW = "mavlink-raw"
SCHEMA_ENCODING = "jsonschema"
META_DRONESWARM = "droneswarm"
META_CONFIG = "config"

TOPIC_RAW_PREFIX = "/mavlink/raw/"
TOPIC_WORLD = "/swarm/world"
TOPIC_LANDMARKS = "/swarm/landmarks"
TOPIC_TARGETS = "/swarm/targets"
TOPIC_POSEGRAPH = "/swarm/posegraph"
TOPIC_EVENTS = "/events"
WORLD_FRAME = "world"


def raw_topic(link: str, direction: str) -> str:
    return f"{TOPIC_RAW_PREFIX}{direction}/{link}"


def drone_topic(sysid: int, what: str) -> str:
    return f"/drone/{sysid}/{what}"


def local_frame(sysid: int) -> str:
    return f"drone{sysid}_local"


_VEC3 = {"type": "array", "items": {"type": ["number", "string"]}, "minItems": 3, "maxItems": 3}
_MAT = {"type": "array", "items": {"type": "array", "items": {"type": ["number", "string"]}}}
_TIME = {"type": "integer", "minimum": 0}

_LANDMARK = {
    "type": "object",
    "properties": {
        "tag_id": {"type": "integer"}, "position_m": _VEC3, "cov_m2": _MAT,
        "n_accepted": {"type": "integer"}, "n_rejected": {"type": "integer"},
        "rule": {"type": "string"}, "conflict": {"type": "boolean"},
    },
    "required": ["tag_id", "position_m", "cov_m2", "n_accepted", "n_rejected", "rule"],
}
_TARGET = {
    "type": "object",
    "properties": {
        "target_id": {"type": "integer"}, "time_us": _TIME, "position_m": _VEC3,
        "velocity_mps": _VEC3, "cov": _MAT, "n_accepted": {"type": "integer"},
        "late_observations": {"type": "integer"}, "refilters": {"type": "integer"},
    },
    "required": ["target_id", "time_us", "position_m", "velocity_mps", "cov", "n_accepted"],
}
_DRONE = {
    "type": "object",
    "properties": {
        "sysid": {"type": "integer"}, "time_us": _TIME, "position_m": _VEC3,
        "yaw_rad": {"type": ["number", "string"]}, "world_from_local": _MAT,
        "frame_known": {"type": "boolean"}, "battery_pct": {"type": ["number", "string"]},
        "mode": {"type": "string"}, "armed": {"type": "boolean"},
        "link_ok": {"type": "boolean"}, "faulty": {"type": "boolean"},
        "fault_evidence": {"type": "string"}, "frame_reason": {"type": "string"},
        "consistency_dof": {"type": "integer"},
        "security": {"type": "object", "additionalProperties": {"type": "integer"}},
    },
    "required": ["sysid", "time_us", "position_m", "yaw_rad", "world_from_local",
                 "frame_known", "mode", "armed", "link_ok"],
}

DRONESWARM_SCHEMAS: dict[str, dict[str, Any]] = {
    "droneswarm.WorldModel": {
        "title": "droneswarm.WorldModel",
        "description": "The swarm's world model snapshot; floats exact (shortest repr).",
        "type": "object",
        "properties": {
            "version": {"type": "integer"}, "time_us": _TIME,
            "origin": {
                "type": "object",
                "properties": {"lat_deg": {"type": "number"}, "lon_deg": {"type": "number"},
                               "alt_m": {"type": "number"}},
                "required": ["lat_deg", "lon_deg", "alt_m"],
            },
            "landmarks": {"type": "array", "items": _LANDMARK},
            "targets": {"type": "array", "items": _TARGET},
            "drones": {"type": "array", "items": _DRONE},
            "rejected_observations": {"type": "integer"},
            "notes": {"type": "array", "items": {"type": "string"}},
        },
        "required": ["version", "time_us", "origin", "landmarks", "targets", "drones"],
    },
    "droneswarm.Observation": {
        "title": "droneswarm.Observation",
        "description": "One observation in the drone's local NED frame, as fused.",
        "type": "object",
        "properties": {
            "source": {"type": "integer"}, "seq": {"type": "integer"}, "time_us": _TIME,
            "kind": {"type": "string"}, "object_id": {"type": "integer"},
            "position_local_m": _VEC3, "cov_m2": _MAT, "drone_position_local_m": _VEC3,
            "drone_yaw_rad": {"type": ["number", "string"]},
        },
        "required": ["source", "seq", "time_us", "kind", "object_id", "position_local_m",
                     "cov_m2"],
    },
    "droneswarm.Mission": {
        "title": "droneswarm.Mission",
        "description": "Mission items (MISSION_ITEM_INT fields) for one drone.",
        "type": "object",
        "properties": {
            "sysid": {"type": "integer"}, "time_us": _TIME,
            "items": {"type": "array", "items": {"type": "object"}},
        },
        "required": ["sysid", "time_us", "items"],
    },
    "droneswarm.MergeResult": {
        "title": "droneswarm.MergeResult",
        "description": "One pose-graph merge: the sha256 of its inputs, why it failed, and "
                       "its result with arrays as dtype, shape and base64 little-endian "
                       "bytes (droneswarm.logs.mergecodec).",
        "type": "object",
        "properties": {"key": {"type": "string"}, "why": {"type": "string"},
                       "result": {"type": ["object", "null"]}},
        "required": ["key", "why", "result"],
    },
    "droneswarm.WorldInputs": {
        "title": "droneswarm.WorldInputs",
        "description": "The events each drone's record folded since the previous message, "
                       "per world version: drones is a list of [sysid, count before them, "
                       "[event, ...]], an event its type code and fields, exact floats "
                       "(droneswarm.logs.inputcodec).",
        "type": "object",
        "properties": {"version": {"type": "integer"}, "drones": {"type": "array"}},
        "required": ["version", "drones"],
    },
    "droneswarm.Json": {
        "title": "droneswarm.Json",
        "description": "A free-form JSON object.",
        "type": "object",
    },
}


def schema_bytes(name: str) -> bytes:
    """The JSON Schema text embedded for `name` (a Foxglove or droneswarm schema)."""
    if name in FOXGLOVE_SCHEMAS:
        return FOXGLOVE_SCHEMAS[name].encode()
    return json.dumps(DRONESWARM_SCHEMAS[name], separators=(",", ":")).encode()


KNOWN_SCHEMAS = frozenset(FOXGLOVE_SCHEMAS) | frozenset(DRONESWARM_SCHEMAS)
