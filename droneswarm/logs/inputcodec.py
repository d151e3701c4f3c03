"""The `/swarm/inputs` channel: every event each drone's record folded, bit for bit.

A world version is a function of each drone's folded events (droneswarm.world.records)
up to its recorded count (droneswarm.world.versions). One message per version carries,
per drone, the events folded since the previous message: `{"version": v, "drones":
[[sysid, start, block], ...]}`, where `start` is the drone's count before the first of
them. So the channel holds, per drone, one gapless stream of events, and
`droneswarm replay --fast` rebuilds every version from it without parsing a MAVLink frame
again.

A drone's events in one message are a block: their type codes in order, and per type
its events' fields in columns, integers as int64 and floats as float64 little-endian
bytes in base64 (bit for bit, NaN payloads included, and about four times cheaper to
write and read than JSON floats), strings as JSON. Events a record only counts (attitude,
GPS status, status text, raw detections: the record reads the Observation derived from
each) are code 0 and read back as `Counted`. Nothing is unpickled or evaluated: every field
is checked for type and shape, and a malformed event raises ValueError naming it.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any, Final, get_args

import numpy as np

from droneswarm.mavlink.events import (
    AttitudeEvent,
    BatteryEvent,
    DetectionEvent,
    Event,
    GlobalPositionEvent,
    GpsEvent,
    LinkEvent,
    MissionProgressEvent,
    ModeEvent,
    Observation,
    ObservationKind,
    PoseEvent,
    SecurityEvent,
    SecurityReason,
    StatusTextEvent,
)
from droneswarm.world.records import COUNTED, Counted

TOPIC_INPUTS = "/swarm/inputs"
SCHEMA_INPUTS = "droneswarm.WorldInputs"

_COUNTED_ONLY: Final = (AttitudeEvent, GpsEvent, StatusTextEvent, DetectionEvent, Counted)
_REASONS: Final = frozenset(get_args(SecurityReason))
_KINDS: Final = frozenset(get_args(ObservationKind))
_MAX_EVENTS: Final = 10**8  # per drone and message: more is a damaged count, not a flight

# type code (0: counted only) -> class; per class its fields' kinds: i int and b bool (in
# the int64 block), f float and a3 / a33 float arrays of shape (3,) / (3, 3) (in the
# float64 block), s str, o int or None, r a SecurityReason, k an observation kind (JSON)
_CLASSES: Final[dict[int, type]] = {1: PoseEvent, 2: Observation, 3: GlobalPositionEvent,
                                    4: ModeEvent, 5: BatteryEvent, 6: LinkEvent,
                                    7: SecurityEvent, 8: MissionProgressEvent}
_KIND_OF: Final = {"position_ned_m": "a3", "velocity_ned_mps": "a3", "position_local_m": "a3",
                   "drone_position_local_m": "a3", "cov_m2": "a33", "reached_seq": "o",
                   "kind": "k"}
_WIDTH: Final = {"f": 1, "a3": 3, "a33": 9}
_SHAPE: Final = {"a3": (3,), "a33": (3, 3)}


@dataclass(frozen=True)
class _Spec:
    code: int
    cls: type
    fields: tuple[tuple[str, str], ...]  # (name, kind) in declaration order
    ints: tuple[str, ...]  # the int64 block's columns
    floats: tuple[tuple[str, str, int], ...]  # (name, kind, first column) of the float block
    n_float: int
    json: tuple[tuple[str, str], ...]  # the JSON part's fields


def _spec(code: int, cls: type) -> _Spec:
    kinds = []
    for f in fields(cls):
        if cls is SecurityEvent and f.name == "reason":
            kind = "r"
        else:
            kind = _KIND_OF.get(f.name) or {"int": "i", "float": "f", "bool": "b",
                                             "str": "s"}[str(f.type)]
        kinds.append((f.name, kind))
    floats, col = [], 0
    for name, kind in kinds:
        if kind in _WIDTH:
            floats.append((name, kind, col))
            col += _WIDTH[kind]
    return _Spec(code, cls, tuple(kinds), tuple(n for n, k in kinds if k in "ib"),
                 tuple(floats), col, tuple((n, k) for n, k in kinds if k in ("s", "o", "r", "k")))


_SPECS: Final = {cls: _spec(code, cls) for code, cls in _CLASSES.items()}
_BY_CODE: Final = {sp.code: sp for sp in _SPECS.values()}


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode()


def _unb64(v: Any, dtype: str, shape: tuple[int, int], what: str) -> np.ndarray:
    if not isinstance(v, str):
        raise ValueError(f"{what} is not base64 text")
    try:
        raw = base64.b64decode(v, validate=True)
    except ValueError:
        raise ValueError(f"{what} is not base64") from None
    want = shape[0] * shape[1] * 8
    if len(raw) != want:
        raise ValueError(f"{what} holds {len(raw)} bytes, {shape[0]} events need {want}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def _encode_class(sp: _Spec, evs: list[Any]) -> dict[str, Any]:
    n = len(evs)
    ints = np.empty((n, len(sp.ints)), dtype="<i8")
    for j, name in enumerate(sp.ints):
        ints[:, j] = [getattr(e, name) for e in evs]  # OverflowError beyond int64
    flo = np.empty((n, sp.n_float), dtype="<f8")
    for name, kind, col in sp.floats:
        if kind == "f":
            flo[:, col] = [getattr(e, name) for e in evs]
        else:
            flo[:, col:col + _WIDTH[kind]] = np.reshape([getattr(e, name) for e in evs],
                                                        (n, _WIDTH[kind]))
    out: dict[str, Any] = {"n": n, "i": _b64(ints, "<i8"), "f": _b64(flo, "<f8")}
    if sp.json:
        out["x"] = [[getattr(e, name) for name, _k in sp.json] for e in evs]
    return out


def encode_events(events: Sequence[Event | Counted]) -> dict[str, Any]:
    """Events as one block of the channel: `order` (each event's type code, 0 for the
    counted-only ones, uint8 base64) and per type its events' fields in columns
    (int64 and float64 little-endian base64, bit for bit; strings and optionals as JSON)."""
    order = bytearray()
    groups: dict[int, list[Any]] = {}
    for ev in events:
        sp = _SPECS.get(type(ev))
        if sp is None:
            if not isinstance(ev, _COUNTED_ONLY):
                raise ValueError(f"no /swarm/inputs encoding for {type(ev).__name__}")
            order.append(0)
            continue
        order.append(sp.code)
        groups.setdefault(sp.code, []).append(ev)
    try:
        classes = {str(c): _encode_class(_BY_CODE[c], evs) for c, evs in sorted(groups.items())}
    except (OverflowError, TypeError, ValueError) as exc:
        raise ValueError(f"an event does not fit /swarm/inputs: {exc}") from None
    return {"order": base64.b64encode(bytes(order)).decode(), "classes": classes}


def _check_json(v: Any, name: str, kind: str) -> Any:
    if kind == "o":
        if v is not None and type(v) is not int:
            raise ValueError(f"{name} is not an integer or null: {v!r:.40}")
        return v
    if not isinstance(v, str):
        raise ValueError(f"{name} is not a string: {v!r:.40}")
    if kind == "r" and v not in _REASONS:
        raise ValueError(f"{name} {v!r:.40} is not a security reason")
    if kind == "k" and v not in _KINDS:
        raise ValueError(f"{name} {v!r:.40} is not an observation kind")
    return v


def _decode_class(sp: _Spec, doc: Any, n_order: int) -> list[Any]:
    name = sp.cls.__name__
    if not isinstance(doc, dict) or type(doc.get("n")) is not int:
        raise ValueError(f"{name}: a block without its count")
    n = doc["n"]
    if n != n_order:
        raise ValueError(f"{name}: {n} events, the order lists {n_order}")
    ints = _unb64(doc.get("i"), "<i8", (n, len(sp.ints)), f"{name} integers").tolist()
    flo = _unb64(doc.get("f"), "<f8", (n, sp.n_float), f"{name} floats")
    xs = doc.get("x", []) if sp.json else []
    if sp.json and (not isinstance(xs, list) or len(xs) != n
                    or not all(isinstance(x, list) and len(x) == len(sp.json) for x in xs)):
        raise ValueError(f"{name}: its strings are not {n} lists of {len(sp.json)}")
    cols: dict[str, Any] = {}
    for j, fname in enumerate(sp.ints):
        col = [row[j] for row in ints]
        if dict(sp.fields)[fname] == "b":
            if any(v not in (0, 1) for v in col):
                raise ValueError(f"{name}.{fname} is not true/false")
            col = [bool(v) for v in col]
        cols[fname] = col
    for fname, kind, c in sp.floats:
        if kind == "f":
            cols[fname] = flo[:, c].tolist()
        else:
            block = flo[:, c:c + _WIDTH[kind]].copy().reshape((n, *_SHAPE[kind]))
            cols[fname] = list(block)
    for j, (fname, kind) in enumerate(sp.json):
        cols[fname] = [_check_json(x[j], f"{name}.{fname}", kind) for x in xs]
    per_field = [cols[fname] for fname, _k in sp.fields]
    return [sp.cls(*args) for args in zip(*per_field, strict=True)] if n else []


def decode_events(block: Any) -> list[Event | Counted]:
    """Inverse of encode_events; ValueError naming what is malformed."""
    if not isinstance(block, dict) or not isinstance(block.get("classes"), dict):
        raise ValueError(f"an events block must hold order and classes: {block!r:.60}")
    try:
        order = base64.b64decode(str(block.get("order")), validate=True)
    except ValueError:
        raise ValueError("the events' order is not base64") from None
    if len(order) > _MAX_EVENTS:
        raise ValueError(f"{len(order)} events in one block")
    counts = np.bincount(np.frombuffer(order, dtype=np.uint8), minlength=256)
    unknown = [c for c in np.flatnonzero(counts) if c and c not in _BY_CODE]
    if unknown:
        raise ValueError(f"unknown event code {unknown[0]}")
    classes = block["classes"]
    extra = set(classes) - {str(c) for c in np.flatnonzero(counts) if c}
    if extra:
        raise ValueError(f"a block for event code {sorted(extra)[0]} the order does not list")
    made = {c: iter(_decode_class(_BY_CODE[c], classes.get(str(c)), int(counts[c])))
            for c in _BY_CODE if counts[c]}
    return [next(made[c]) if c else COUNTED for c in order]


def inputs_doc(version: int, slices: Sequence[tuple[int, int, Sequence[Event | Counted]]]
               ) -> dict[str, Any]:
    """One message: the events (sysid, count before them, events) a version added."""
    return {"version": int(version),
            "drones": [[int(s), int(start), encode_events(evs)] for s, start, evs in slices]}


class InputStreams:
    """Every drone's folded events, put back together from the channel's messages in log
    order: `events[sysid]` is gapless from the drone's first event."""

    def __init__(self) -> None:
        self.events: dict[int, list[Event | Counted]] = {}
        self.messages = 0

    def add(self, doc: Mapping[str, Any]) -> None:
        """One message; ValueError if it is malformed or leaves a gap in a drone's events."""
        drones = doc.get("drones") if isinstance(doc, Mapping) else None
        if not isinstance(drones, list):
            raise ValueError(f"an inputs message without a drones list: {doc!r:.80}")
        for entry in drones:
            if (not isinstance(entry, list) or len(entry) != 3 or type(entry[0]) is not int
                    or type(entry[1]) is not int):
                raise ValueError(f"a drone entry must be [sysid, start, events]: {entry!r:.80}")
            sysid, start, items = entry
            have = self.events.setdefault(sysid, [])
            if start != len(have):
                raise ValueError(f"drone {sysid}: events from {start} follow {len(have)} "
                                 f"(a gap or an overlap)")
            try:
                have.extend(decode_events(items))
            except ValueError as exc:
                raise ValueError(f"drone {sysid}, from event {start}: {exc}") from None
        self.messages += 1

    def covers(self, counts: Mapping[int, int] | Sequence[tuple[int, int]]) -> str:
        """"" if every (sysid, count) is held, else what is missing."""
        pairs = counts.items() if isinstance(counts, Mapping) else counts
        for s, n in pairs:
            have = len(self.events.get(s, ()))
            if n > have:
                return f"drone {s}: {n} events needed, {have} recorded"
        return ""

