"""The /swarm/inputs codec: every event a record folds reads back bit for bit, and a
damaged or forged message is refused by name, never half-read (droneswarm.logs.inputcodec).
"""

from __future__ import annotations

import base64
import json
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.logs.exactjson import dumps
from droneswarm.logs.inputcodec import InputStreams, decode_events, encode_events, inputs_doc
from droneswarm.mavlink.events import (
    AttitudeEvent,
    BatteryEvent,
    DetectionEvent,
    GlobalPositionEvent,
    GpsEvent,
    LinkEvent,
    MissionProgressEvent,
    ModeEvent,
    Observation,
    PoseEvent,
    SecurityEvent,
    StatusTextEvent,
)
from droneswarm.world.records import COUNTED, Counted

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
ints = st.integers(min_value=-(2**63), max_value=2**63 - 1)
text = st.text(max_size=12)


def arr(*shape: int) -> st.SearchStrategy[np.ndarray]:
    n = int(np.prod(shape))
    return st.lists(floats, min_size=n, max_size=n).map(
        lambda v: np.array(v, dtype=float).reshape(shape))


events = st.one_of(
    st.builds(PoseEvent, ints, ints, ints, arr(3), arr(3), floats),
    st.builds(Observation, ints, ints, ints, st.sampled_from(["tag", "target"]), ints, arr(3),
              arr(3, 3), arr(3), floats),
    st.builds(GlobalPositionEvent, ints, ints, ints, floats, floats, floats, floats, arr(3),
              floats),
    st.builds(ModeEvent, ints, ints, text, st.booleans(), ints),
    st.builds(BatteryEvent, ints, ints, floats, floats, floats),
    st.builds(LinkEvent, ints, ints, st.booleans(), text),
    st.builds(SecurityEvent, ints, ints, st.sampled_from(["unsigned", "replayed", "crc"]),
              ints, text, text),
    st.builds(MissionProgressEvent, ints, ints, ints, st.none() | ints, ints),
    st.builds(AttitudeEvent, ints, ints, ints, floats, floats, floats),
    st.builds(GpsEvent, ints, ints, ints, ints),
    st.builds(StatusTextEvent, ints, ints, ints, text),
    st.builds(DetectionEvent, ints, ints, ints, st.sampled_from(["tag", "target"]), ints, ints,
              arr(3), arr(3), arr(4)),
    st.just(COUNTED),
)

_COUNTED_ONLY = (AttitudeEvent, GpsEvent, StatusTextEvent, DetectionEvent, Counted)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.shape == b.shape and a.dtype == b.dtype
                and a.tobytes() == b.tobytes())  # NaN payloads and -0.0 included
    if isinstance(a, float):
        return isinstance(b, float) and struct.pack("<d", a) == struct.pack("<d", b)
    return type(a) is type(b) and a == b


@settings(max_examples=300, deadline=None)
@given(st.lists(events, max_size=30))
def test_every_event_reads_back_bit_for_bit_through_json(evs: list[Any]) -> None:
    doc = json.loads(dumps(inputs_doc(7, [(3, 0, evs)])))  # the bytes a log holds
    back = decode_events(doc["drones"][0][2])
    assert len(back) == len(evs)  # counted-only events keep their place, so the cuts hold
    for a, b in zip(evs, back, strict=True):
        if isinstance(a, _COUNTED_ONLY):
            assert b is COUNTED
            continue
        assert type(b) is type(a)
        for name in a.__slots__:
            assert _same(getattr(a, name), getattr(b, name)), (name, a, b)


def test_counted_only_events_keep_their_place_and_count() -> None:
    att = AttitudeEvent(1, 2, 3, 0.1, 0.2, 0.3)
    pose = PoseEvent(1, 5, 6, np.zeros(3), np.ones(3), 0.5)
    block = encode_events([att, att, pose, att])
    assert base64.b64decode(block["order"]) == bytes([0, 0, 1, 0])
    assert list(block["classes"]) == ["1"] and block["classes"]["1"]["n"] == 1
    back = decode_events(block)
    assert back[:2] == [COUNTED, COUNTED] and back[3] is COUNTED
    assert isinstance(back[2], PoseEvent) and back[2].yaw_rad == 0.5


def _good() -> dict[str, Any]:
    obs = Observation(1, 0, 5, "tag", 3, np.zeros(3), np.eye(3), np.zeros(3), 0.0)
    sec = SecurityEvent(1, 9, "crc", 2, "bad crc", "udpin://127.0.0.1:1")
    return json.loads(dumps(encode_events([PoseEvent(1, 5, 6, np.zeros(3), np.ones(3), 0.5),
                                           obs, sec, AttitudeEvent(1, 2, 3, 0, 0, 0)])))


def _edit(path: tuple[str, ...], value: Any) -> dict[str, Any]:
    doc = _good()
    d = doc
    for k in path[:-1]:
        d = d[k]
    if value is _DROP:
        del d[path[-1]]
    else:
        d[path[-1]] = value
    return doc


_DROP = object()
_B64 = base64.b64encode


@pytest.mark.parametrize(("block", "says"), [
    (_edit(("order",), _B64(bytes([1, 9])).decode()), "unknown event code 9"),
    (_edit(("order",), "***"), "the events' order is not base64"),
    (_edit(("classes", "1", "n"), 2), "PoseEvent: 2 events, the order lists 1"),
    (_edit(("classes", "1", "n"), True), "PoseEvent: a block without its count"),
    (_edit(("classes", "1"), _DROP), "PoseEvent: a block without its count"),
    (_edit(("classes", "1", "f"), _B64(bytes(8)).decode()),
     "PoseEvent floats holds 8 bytes, 1 events need 56"),
    (_edit(("classes", "1", "i"), 42), "PoseEvent integers is not base64 text"),
    (_edit(("classes", "5"), {"n": 1, "i": "", "f": ""}),
     "a block for event code 5 the order does not list"),
    (_edit(("classes", "7", "x"), [[1, "", ""]]), "SecurityEvent.reason is not a string"),
    (_edit(("classes", "7", "x"), [["sudo", "", ""]]), "is not a security reason"),
    (_edit(("classes", "7", "x"), [["crc", ""]]), "its strings are not 1 lists of 3"),
    (_edit(("classes", "2", "x"), [["car"]]), "Observation.kind 'car' is not an observation"),
    (_edit(("classes",), []), "an events block must hold order and classes"),
    ("pose", "an events block must hold order and classes"),
])
def test_a_malformed_block_is_refused_by_name(block: Any, says: str) -> None:
    with pytest.raises(ValueError) as exc:
        decode_events(block)
    assert says in str(exc.value)


def test_a_bool_field_must_read_as_zero_or_one() -> None:
    block = json.loads(dumps(encode_events([LinkEvent(1, 2, True, "timeout")])))
    ints = np.frombuffer(base64.b64decode(block["classes"]["6"]["i"]), "<i8").copy()
    ints[2] = 7  # sysid, rx_time_us, up
    block["classes"]["6"]["i"] = _B64(ints.tobytes()).decode()
    with pytest.raises(ValueError, match="LinkEvent.up is not true/false"):
        decode_events(block)


def test_an_event_that_does_not_fit_is_refused_when_written() -> None:
    with pytest.raises(ValueError, match="an event does not fit /swarm/inputs"):
        encode_events([PoseEvent(1, 2**70, 0, np.zeros(3), np.zeros(3), 0.0)])
    with pytest.raises(ValueError, match="an event does not fit /swarm/inputs"):
        encode_events([PoseEvent(1, 0, 0, np.zeros(4), np.zeros(3), 0.0)])


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=0), st.integers(min_value=0, max_value=255))
def test_a_flipped_byte_reads_as_events_or_is_refused_with_a_value_error(where: int,
                                                                         value: int) -> None:
    doc = _good()
    text = bytearray(dumps(doc))
    text[where % len(text)] = value
    try:
        block = json.loads(bytes(text))
    except (ValueError, UnicodeDecodeError):
        return  # the JSON itself is gone: FlightLog reports such a message
    try:
        decode_events(block)
    except ValueError:
        pass


def _nested(inner: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    return st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=3), inner, max_size=3)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=4),
    _nested, max_leaves=30)


@settings(max_examples=300, deadline=None)
@given(json_values | st.dictionaries(st.sampled_from(["order", "classes"]), json_values))
def test_any_json_reads_as_events_or_is_refused_with_a_value_error(doc: Any) -> None:
    try:
        out = decode_events(doc)
    except ValueError:
        return
    assert isinstance(out, list)  # it did read: every item was a well-formed event


def test_streams_refuse_a_gap_or_an_overlap_and_report_what_is_missing() -> None:
    pose = PoseEvent(1, 5, 6, np.zeros(3), np.zeros(3), 0.0)
    s = InputStreams()
    s.add(inputs_doc(1, [(1, 0, [pose, pose]), (2, 0, [pose])]))
    s.add(inputs_doc(2, [(1, 2, [pose])]))
    assert len(s.events[1]) == 3 and s.messages == 2
    assert s.covers([(1, 3), (2, 1)]) == ""
    assert s.covers({1: 4}) == "drone 1: 4 events needed, 3 recorded"
    assert s.covers([(5, 1)]) == "drone 5: 1 events needed, 0 recorded"
    with pytest.raises(ValueError, match="drone 1: events from 5 follow 3"):
        s.add(inputs_doc(3, [(1, 5, [pose])]))
    with pytest.raises(ValueError, match="drone 2: events from 0 follow 1"):
        s.add(inputs_doc(3, [(2, 0, [pose])]))
    with pytest.raises(ValueError, match="drone 1, from event 3: an events block must hold"):
        s.add({"version": 3, "drones": [[1, 3, [[42]]]]})
    with pytest.raises(ValueError, match="without a drones list"):
        s.add({"version": 3})
    with pytest.raises(ValueError, match=r"must be \[sysid, start, events\]"):
        s.add({"version": 3, "drones": [[1, "3", []]]})
    with pytest.raises(ValueError, match="no /swarm/inputs encoding for str"):
        encode_events(["pose"])  # type: ignore[list-item]
