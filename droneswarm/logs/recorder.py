"""FlightRecorder: one MCAP flight log per run, raw MAVLink plus decoded channels for Foxglove.

It is the transport's RawTap (`open_link(url, raw_tap=recorder.tap)`): every frame received
or sent goes byte for byte onto `/mavlink/raw/<rx|tx>/<link>`, which alone reproduces a run
on replay. The supervisor adds decoded channels with the `write_*` methods (layout and
encodings: droneswarm.logs.schemas).

Why mcap + JSON schemas and not foxglove-sdk: measured here (20 000 LocationFix messages,
zstd, 64 KiB chunks) foxglove-sdk 0.30 took 3.9 us per message and 618 kB, mcap + JSON
13 us (7 us of it json.dumps) and 566 kB. Decoded channels run at tens to hundreds of
messages per second, so both cost well under 1% of a core, and the hot path, raw frames,
costs the caller a deque append here (0.03 us; packing ~0.6 us in the writer thread)
against 1.4 us in the caller through the SDK's custom channel. JSON keeps
floats exact for the replay equality check, is readable by Node.js and any JSON tool
without protobuf descriptors, needs no extra compiled dependency, and leaves chunking and
flushing (crash safety) under our control.

Cheap for the event loop: `tap` is a deque append (0.03 us), `write_pose` and friends a
json.dumps and a deque append (12-22 us), `write_world` a deque append (the snapshot is
immutable and encoded in the writer thread). The writer thread packs the queue in
vectorised batches (mcapwrite), compresses (zstd level 1) and writes: about 1 us of CPU
per raw frame. bench/recording.py measures it on the ingest benchmark's paths.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import platform
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from operator import attrgetter
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from droneswarm.logs import foxglove_msgs as fx
from droneswarm.logs.errors import LogError
from droneswarm.logs.exactjson import dumps, f2j
from droneswarm.logs.mcapwrite import McapFileWriter, WriterStats
from droneswarm.logs.schemas import (
    ENCODING_JSON,
    ENCODING_RAW,
    FORMAT_VERSION,
    KNOWN_SCHEMAS,
    META_CONFIG,
    META_DRONESWARM,
    SCHEMA_ENCODING,
    TOPIC_EVENTS,
    TOPIC_LANDMARKS,
    TOPIC_POSEGRAPH,
    TOPIC_TARGETS,
    TOPIC_WORLD,
    WORLD_FRAME,
    drone_topic,
    local_frame,
    raw_topic,
    schema_bytes,
)
from droneswarm.logs.worldcodec import observation_to_json, world_to_json
from droneswarm.mavlink.events import Observation
from droneswarm.mavlink.mission_items import MissionItemInt
from droneswarm.mavlink.raw import Direction, RawTap
from droneswarm.world import WorldModel

log = logging.getLogger(__name__)

FLIGHT_FILE = "flight.mcap"
UNIX_2001_US = 978_307_200_000_000
"""Receipt times are Unix microseconds; a log time before 2001 is vehicle or sim time
given where receipt time belongs (counted in FlightRecorder.off_clock)."""
Mirror = Callable[[str, str, int, bytes], None]
"""mirror(topic, schema name, log_time_ns, JSON bytes): a decoded message as written."""
_LINK, _DIR, _TIME, _DATA = (attrgetter(a) for a in ("link", "direction", "time_us", "data"))
VERSIONED_PACKAGES = ("droneswarm", "pymavlink", "numpy", "gtsam", "mcap", "zstandard")
_GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}  # MAV_FRAME_GLOBAL* (x, y = lat, lon degE7)

_LANDMARK_RGBA = fx.color(0.1, 0.8, 0.2, 0.5)
_CONFLICT_RGBA = fx.color(1.0, 0.6, 0.0, 0.6)
_TARGET_RGBA = fx.color(0.9, 0.1, 0.1, 0.5)
_TEXT_RGBA = fx.color(1.0, 1.0, 1.0, 1.0)
_EDGE_RGBA = fx.color(0.2, 0.5, 1.0, 1.0)
_CLOSURE_RGBA = fx.color(1.0, 0.2, 1.0, 1.0)


def package_versions() -> dict[str, str]:
    out = {}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["python"] = platform.python_version()
    return out


def _json_text(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=str, indent=2)


class FlightRecorder:
    """Records one run to `path` (a .mcap file, or a folder that gets `flight.mcap`).

    The file is created at construction (never overwriting one); use as a context manager
    (sync or async) or call close(). Times (`time_us`) are the links' time base: wall clock
    microseconds live, the recorded times on replay.

    Threading: `tap` is a deque's append (about 30 ns, never blocks, never raises); the
    `write_*` methods encode JSON in the caller and queue it. A writer thread wakes every
    `drain_interval_s`, packs what is queued in one vectorised batch, seals chunks (by size,
    or when `max_chunk_age_s` old) and writes them. A run killed with SIGKILL loses what
    was queued or in the open chunk: at most max_chunk_age_s + drain_interval_s of data.
    If writing fails (disk full), further frames are counted in `dropped` and close()
    raises LogError.
    """

    tap: RawTap
    """RawTap: record one frame byte for byte (no I/O, no parsing, any thread)."""

    def __init__(
        self,
        path: Path,
        *,
        config: Mapping[str, Any],
        scenario: Mapping[str, Any] | None = None,
        name: str = "flight",
        chunk_size: int = 128 * 1024,
        max_chunk_age_s: float = 0.5,
        drain_interval_s: float = 0.2,
        mirror: Mirror | None = None,
    ) -> None:
        path = Path(path)
        self.path = path / FLIGHT_FILE if path.is_dir() else path
        self.name = name
        self._w = McapFileWriter(
            self.path, chunk_size=chunk_size,
            library=f"droneswarm {package_versions()['droneswarm']} (mcap-python records)",
        )
        self._raw_q: deque[Any] = deque()  # RawFrames (tap) and (key, t, data) (raw_sink)
        self.tap = self._raw_q.append
        self._q: deque[tuple[Any, ...]] = deque()
        self._raw_ids: dict[tuple[str, str], int] = {}
        self._json_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self.frames = 0  # raw frames written
        self.dropped = 0  # frames and messages lost to a write failure
        self.writer_cpu_s = 0.0  # CPU time the writer thread spent packing and writing
        self.bad_items = 0  # queued items that could not be encoded (logged, skipped)
        self.off_clock = 0  # decoded messages whose log time is not Unix time (see UNIX_2001_US)
        self.mirror_errors = 0  # mirror calls that raised (logged; the file is unaffected)
        self._mirror = mirror
        self._error: BaseException | None = None
        self._max_age_s = max_chunk_age_s
        self._interval_s = drain_interval_s
        self._wake = threading.Event()
        self._stopping = False
        self._closed = False
        now = datetime.now(UTC)
        info = {"format_version": str(FORMAT_VERSION), "name": name,
                "created_utc": now.isoformat(), **package_versions()}
        self._w.add_metadata(META_DRONESWARM, info)
        config_text = _json_text(dict(config))
        self._w.add_metadata(META_CONFIG, {"json": config_text})
        t_ns = int(now.timestamp() * 1e9)
        self._w.add_attachment("config.json", "application/json", config_text.encode(), t_ns)
        if scenario is not None:
            scenario_text = _json_text(dict(scenario))
            self._w.add_metadata("scenario", {"json": scenario_text})
            self._w.add_attachment("scenario.json", "application/json",
                                   scenario_text.encode(), t_ns)
        self._thread = threading.Thread(target=self._run, name=f"recorder {self.path.name}",
                                        daemon=True)
        self._thread.start()

    # ----- lifetime -----

    def close(self) -> None:
        """Write what is queued, finish the file (summary, indexes). Idempotent.

        Blocks for the last batch (milliseconds); from a coroutine use `await aclose()`.
        """
        if self._closed:
            return
        self._closed = True
        self._stopping = True
        self._wake.set()
        self._thread.join()
        if self._error is None:
            try:
                self._w.finish()
            except OSError as e:
                self._error = e
        else:
            self._w.abandon()
        if self._error is not None:
            raise LogError(self.path, f"writing the log failed ({self.dropped} messages lost): "
                           f"{self._error}") from self._error

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    async def __aenter__(self) -> FlightRecorder:
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await asyncio.to_thread(self.close)

    @property
    def stats(self) -> WriterStats:
        """What has reached the file (messages, chunks, bytes)."""
        return self._w.stats

    def flush(self, timeout_s: float = 10.0) -> None:
        """Write everything queued so far to the file (seals the open chunk); blocks until
        done or timeout_s."""
        self._check()
        done = threading.Event()
        self._q.append(("flush", done))
        self._wake.set()
        if not done.wait(timeout_s):
            raise LogError(self.path, f"flush did not finish in {timeout_s} s")
        self._check()  # the write may have failed

    def _check(self) -> None:
        if self._closed:
            raise LogError(self.path, "the log is already finished")
        if self._error is not None:
            raise LogError(self.path, f"writing the log failed: {self._error}") from self._error

    # ----- writer thread -----

    def _run(self) -> None:
        while True:
            self._wake.wait(self._interval_s)
            self._wake.clear()
            stopping = self._stopping  # read before draining: all earlier items are queued
            if self._error is None:
                t_cpu = time.thread_time()
                try:
                    self._drain()
                    if not stopping:
                        self._w.seal_if_older(self._max_age_s)
                except Exception as e:  # disk full, bad item: stop writing, keep counting
                    self._error = e
                self.writer_cpu_s += time.thread_time() - t_cpu
            if self._error is not None:
                self._discard()
            if stopping:
                return

    def _drain(self) -> None:
        q, raw = self._q, self._raw_q
        items = [q.popleft() for _ in range(len(q))]
        frames = [raw.popleft() for _ in range(len(raw))]
        try:
            self._write_items(frames, items)
        except Exception as e:
            self._error = e  # before waking flush() callers, so they see it
            self.dropped += len(frames) + sum(1 for it in items if it[0] != "flush")
            for item in items:  # nobody waits forever on a flush the failure swallowed
                if item[0] == "flush":
                    item[1].set()
            raise

    def _write_items(self, frames: list[Any], items: list[tuple[Any, ...]]) -> None:
        if frames:
            self._write_frames(frames)
        for item in items:
            kind = item[0]
            if kind == "json":
                _, topic, schema, t_ns, data, pub_ns = item
                cid = self._json_ids.get(topic)
                if cid is None:
                    cid = self._json_channel(topic, schema)
                self._w.add_message(cid, t_ns, data, pub_ns)
                self._mirrored(topic, schema, t_ns, data)
            elif kind == "world":
                _, t_us, world = item
                try:
                    encoded = self._encode_world(t_us, world)
                except (ValueError, TypeError) as e:  # a bad snapshot must not stop the log
                    self.bad_items += 1
                    log.warning("%s: world model v%s not recorded: %s", self.path,
                                getattr(world, "version", "?"), e)
                    continue
                for topic, schema, data in encoded:
                    cid = self._json_ids.get(topic)
                    if cid is None:
                        cid = self._json_channel(topic, schema)
                    self._w.add_message(cid, t_us * 1000, data, world.time_us * 1000)
                    self._mirrored(topic, schema, t_us * 1000, data)
            elif kind == "flush":
                self._w.flush()
                item[1].set()

    def _mirrored(self, topic: str, schema: str, t_ns: int, data: bytes) -> None:
        if self._mirror is None:
            return
        try:
            self._mirror(topic, schema, t_ns, data)
        except Exception as e:  # a live viewer's failure must not stop the log
            self.mirror_errors += 1
            if self.mirror_errors == 1:
                log.warning("%s: live mirror failed: %r (further failures counted)",
                            self.path, e)

    def _write_frames(self, frames: list[Any]) -> None:
        """Frames in recorded order: RawFrames (from tap) and/or (key, time_us, data)
        tuples (from raw_sink)."""
        n = len(frames)
        kinds = set(map(type, frames))
        if tuple in kinds:
            if len(kinds) > 1:  # both paths in one batch: normalise, keeping the order
                frames = [x if type(x) is tuple else ((x.link, x.direction), x.time_us, x.data)
                          for x in frames]
            keys, times, datas = zip(*frames, strict=True)
            times_ns = np.array(times, dtype=np.uint64) * np.uint64(1000)
            data_list = list(datas)
        else:
            times_ns = np.fromiter(map(_TIME, frames), np.uint64, n) * np.uint64(1000)
            data_list = list(map(_DATA, frames))
            links, dirs = set(map(_LINK, frames)), set(map(_DIR, frames))
            if len(links) == 1 and len(dirs) == 1:  # one link and direction: no key tuples
                key = (links.pop(), dirs.pop())
                cids = np.full(n, self._raw_id(*key), dtype=np.uint16)
                self._w.add_batch(cids, times_ns, data_list)
                self.frames += n
                return
            keys = tuple(zip(map(_LINK, frames), map(_DIR, frames), strict=True))
        if keys.count(keys[0]) == n:  # one link and direction: the usual
            cids = np.full(n, self._raw_id(*keys[0]), dtype=np.uint16)
        else:
            for key in dict.fromkeys(keys):
                self._raw_id(*key)
            cids = np.array(list(map(self._raw_ids.__getitem__, keys)), dtype=np.uint16)
        self._w.add_batch(cids, times_ns, data_list)
        self.frames += n

    def _raw_id(self, link: str, direction: str) -> int:
        cid = self._raw_ids.get((link, direction))
        if cid is None:
            cid = self._raw_ids[(link, direction)] = self._w.register_channel(
                raw_topic(link, direction), ENCODING_RAW, 0,
                {"link": link, "direction": direction})
        return cid

    def _discard(self) -> None:
        q, raw = self._q, self._raw_q
        for _ in range(len(q)):
            item = q.popleft()
            if item[0] == "flush":
                item[1].set()
            else:
                self.dropped += 1
        n = len(raw)
        for _ in range(n):
            raw.popleft()
        self.dropped += n

    def _json_channel(self, topic: str, schema: str) -> int:
        sid = self._schema_ids.get(schema)
        if sid is None:
            sid = self._w.register_schema(schema, SCHEMA_ENCODING, schema_bytes(schema))
            self._schema_ids[schema] = sid
        cid = self._w.register_channel(topic, ENCODING_JSON, sid, {})
        self._json_ids[topic] = cid
        return cid

    def raw_sink(self, link: str, direction: Direction) -> Callable[[bytes, int], None]:
        """A faster tap for one link and direction: `sink(data, time_us)` records exactly
        what `tap(RawFrame(time_us, link, direction, data))` would, without building a
        RawFrame per frame (a transport that knows its link name can hold one sink per
        direction). Frames from sinks and from `tap` keep one recorded order."""
        key = (link, direction)
        append = self._raw_q.append

        def sink(data: bytes, time_us: int) -> None:
            append((key, time_us, data))

        return sink

    # ----- JSON channels -----

    def write_json(self, topic: str, time_us: int, obj: Mapping[str, Any],
                   schema: str = "droneswarm.Json", publish_time_us: int | None = None) -> None:
        """Any JSON object on `topic` (floats must be finite: use exactjson.f2j).

        time_us: receipt time, Unix microseconds (the log's one clock: log_time);
        publish_time_us: the vehicle's or simulator's own time, if any (publish_time)."""
        time_us = self._stamp(topic, time_us)
        try:
            data = dumps(obj)
        except (TypeError, ValueError) as e:
            raise LogError(self.path, f"message on {topic} is not JSON: {e}") from e
        self._queue_json(topic, time_us, data, schema, publish_time_us)

    def write_json_bytes(self, topic: str, time_us: int, data: bytes,
                         schema: str = "droneswarm.Json") -> None:
        """A JSON message already encoded (a replay copying what it read and checked from
        another log); time_us as write_json's."""
        self._queue_json(topic, self._stamp(topic, time_us), bytes(data), schema, None)

    def _stamp(self, topic: str, time_us: int) -> int:
        """time_us as an int, counted when it is not on the Unix clock (the recorder must
        still be open)."""
        self._check()
        time_us = int(time_us)
        if time_us < UNIX_2001_US:
            self._off_clock(topic, time_us)
        return time_us

    def _queue_json(self, topic: str, time_us: int, data: bytes, schema: str,
                    publish_time_us: int | None) -> None:
        if schema not in KNOWN_SCHEMAS:
            raise LogError(self.path, f"unknown schema {schema!r} for {topic}")
        pub_ns = None if publish_time_us is None else max(int(publish_time_us), 0) * 1000
        self._q.append(("json", topic, schema, time_us * 1000, data, pub_ns))

    def _off_clock(self, topic: str, time_us: int) -> None:
        self.off_clock += 1
        if self.off_clock == 1:
            log.warning("%s: %s written at %d us, which is not receipt time on the Unix "
                        "clock (vehicle time?); further ones are counted in off_clock",
                        self.path, topic, time_us)

    def write_location_fix(self, sysid: int, time_us: int, lat_deg: float, lon_deg: float,
                           alt_m: float, cov_ned_m2: np.ndarray | None = None) -> None:
        """GPS fix; cov_ned_m2: (3, 3) NED position covariance or None if unknown."""
        _check_shape("cov_ned_m2", cov_ned_m2, (3, 3), self.path)
        msg = fx.location_fix(time_us, f"drone{sysid}", lat_deg, lon_deg, alt_m, cov_ned_m2)
        self.write_json(drone_topic(sysid, "fix"), time_us, msg, "foxglove.LocationFix")

    def write_pose(self, sysid: int, time_us: int, position_m: np.ndarray, yaw_rad: float,
                   frame_id: str | None = None) -> None:
        """position_m: (3,) NED in frame_id (default: the drone's local frame)."""
        _check_shape("position_m", position_m, (3,), self.path)
        msg = fx.pose_in_frame(time_us, frame_id or local_frame(sysid), position_m, yaw_rad)
        self.write_json(drone_topic(sysid, "pose"), time_us, msg, "foxglove.PoseInFrame")

    def write_frame_transform(self, sysid: int, time_us: int,
                              world_from_local: np.ndarray) -> None:
        """world_from_local: (4, 4) homogeneous transform, drone local NED -> world NED."""
        _check_shape("world_from_local", world_from_local, (4, 4), self.path)
        msg = fx.frame_transform(time_us, WORLD_FRAME, local_frame(sysid), world_from_local)
        self.write_json(drone_topic(sysid, "tf"), time_us, msg, "foxglove.FrameTransform")

    def write_detection(self, time_us: int, obs: Observation) -> None:
        """One observation (exact floats) on /drone/<source>/detections, logged at receipt
        time_us; the vehicle's time (obs.time_us) is its publish_time and in the message."""
        self.write_json(drone_topic(obs.source, "detections"), time_us,
                        observation_to_json(obs), "droneswarm.Observation",
                        publish_time_us=obs.time_us)

    def write_truth(self, sysid: int, time_us: int, position_m: np.ndarray, yaw_rad: float,
                    sim_time_us: int | None = None) -> None:
        """The simulator's true pose of a drone (when there is one), in the world frame:
        position_m (3,) NED. Logged at receipt time_us; sim_time_us as publish_time."""
        _check_shape("position_m", position_m, (3,), self.path)
        msg = fx.pose_in_frame(time_us, WORLD_FRAME, position_m, yaw_rad)
        self.write_json(drone_topic(sysid, "truth"), time_us, msg, "foxglove.PoseInFrame",
                        publish_time_us=sim_time_us)

    def write_world(self, world: WorldModel, time_us: int | None = None) -> None:
        """The exact world model on /swarm/world, and landmarks / targets as SceneUpdates.

        time_us: receipt time of the build (the log's clock); the world's own time
        (world.time_us, vehicle time) is the publish_time and in the message. The
        snapshot is immutable, so it is encoded in the writer thread: the caller pays
        a deque append, not the ~1.5 ms of JSON for a dozen landmarks."""
        self._check()
        if not isinstance(world, WorldModel):
            raise LogError(self.path, f"write_world needs a WorldModel, got {type(world)}")
        t = world.time_us if time_us is None else int(time_us)
        if t < UNIX_2001_US:
            self._off_clock("/swarm/world", t)
        self._q.append(("world", t, world))

    def _encode_world(self, t: int, world: WorldModel) -> list[tuple[str, str, bytes]]:
        """(topic, schema, JSON bytes) of the three world channels. Writer thread."""
        lms = []
        for tag_id in sorted(world.landmarks):
            lm = world.landmarks[tag_id]
            if not np.isfinite(lm.position_m).all():
                continue  # nothing to draw; /swarm/world still has it
            rgba = _CONFLICT_RGBA if lm.conflict else _LANDMARK_RGBA
            label = f"tag {tag_id} σ={lm.sigma_m:.2f} m n={lm.n_accepted}"
            lms.append(fx.entity(t, WORLD_FRAME, f"tag{tag_id}",
                                 spheres=[fx.ellipsoid(lm.position_m, lm.cov_m2, rgba)],
                                 texts=[fx.text(lm.position_m, label, _TEXT_RGBA)]))
        tgs = []
        for tid in sorted(world.targets):
            tg = world.targets[tid]
            if not np.isfinite(tg.position_m).all():
                continue
            cov = np.asarray(tg.cov)[:3, :3]
            sigma = float(np.sqrt(max(np.trace(cov), 0.0) / 3.0))
            tgs.append(fx.entity(t, WORLD_FRAME, f"target{tid}",
                                 spheres=[fx.ellipsoid(tg.position_m, cov, _TARGET_RGBA)],
                                 texts=[fx.text(tg.position_m, f"target {tid} σ={sigma:.2f} m",
                                                _TEXT_RGBA)]))
        return [(TOPIC_WORLD, "droneswarm.WorldModel", dumps(world_to_json(world))),
                (TOPIC_LANDMARKS, "foxglove.SceneUpdate", dumps(fx.scene_update(t, lms))),
                (TOPIC_TARGETS, "foxglove.SceneUpdate", dumps(fx.scene_update(t, tgs)))]

    def write_pose_graph(self, time_us: int, nodes_m: np.ndarray, edges: np.ndarray,
                         closures: np.ndarray | None = None) -> None:
        """nodes_m: (N, 3) world NED; edges, closures: (E, 2) node indices, drawn as lines."""
        nodes = np.asarray(nodes_m, dtype=float).reshape(-1, 3)
        lines = []
        for pairs, rgba in ((edges, _EDGE_RGBA), (closures, _CLOSURE_RGBA)):
            if pairs is None or len(pairs) == 0:
                continue
            idx = np.asarray(pairs, dtype=int).reshape(-1, 2)
            if idx.min() < 0 or idx.max() >= len(nodes):
                raise LogError(self.path, f"pose graph edge index out of range 0..{len(nodes)-1}")
            lines.append(fx.line_list([nodes[i] for i in idx.reshape(-1)], rgba))
        ent = fx.entity(time_us, WORLD_FRAME, "posegraph", lines=lines)
        self.write_json(TOPIC_POSEGRAPH, time_us, fx.scene_update(time_us, [ent]),
                        "foxglove.SceneUpdate")

    def write_mission(self, sysid: int, time_us: int, items: Sequence[MissionItemInt]) -> None:
        """Mission items as uploaded (exact), and their global waypoints as GeoJSON."""
        rows = [{k: (f2j(v) if isinstance(v, float) else v)
                 for k, v in dataclasses.asdict(it).items()} for it in items]
        self.write_json(drone_topic(sysid, "mission"), time_us,
                        {"sysid": sysid, "time_us": int(time_us), "items": rows},
                        "droneswarm.Mission")
        coords = [[it.y / 1e7, it.x / 1e7] for it in items
                  if it.frame in _GLOBAL_FRAMES and (it.x or it.y)]
        geo = {"type": "FeatureCollection", "features": [{
            "type": "Feature", "properties": {"name": f"drone {sysid} mission"},
            "geometry": {"type": "LineString", "coordinates": coords}}]}
        self.write_json(drone_topic(sysid, "mission_map"), time_us,
                        {"geojson": json.dumps(geo)}, "foxglove.GeoJSON")

    def write_log(self, time_us: int, level: str | int, name: str, message: str) -> None:
        """An event for the Log panel. level: debug / info / warning / error / fatal or 0-5."""
        self.write_json(TOPIC_EVENTS, time_us, fx.log(time_us, level, name, message),
                        "foxglove.Log")


def _check_shape(name: str, a: np.ndarray | None, shape: tuple[int, ...], path: Path) -> None:
    if a is not None and np.shape(a) != shape:
        raise LogError(path, f"{name} must have shape {shape}, got {np.shape(a)}")
