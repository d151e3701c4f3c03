"""Detections (TARGET_RELATIVE, LANDING_TARGET) -> Observations in the drone's local NED frame.

Why here: the vehicle reports a detection in its body (or an offset) frame at its capture
time; fusion wants the tag's position in the drone's local frame with a covariance. This
module holds the pose history the conversion needs and the bookkeeping around it. The
math is droneswarm.perception.geometry's (body_to_local, interpolate_position,
interpolate_yaw, shared with the companion-computer side); this module re-states it in
`local_from_body` without the per-call argument validation, because the adapter runs it
for every detection on the ingest path (the validated version cost ~300 us a call, most
of the adapter's time in bench/ingest.py). tests/mavlink/test_observe_math.py checks the
two agree on random inputs; inputs are checked for finiteness here once.

Pose at the detection time: linear interpolation of LOCAL_POSITION_NED samples (yaw and
attitude from ATTITUDE samples) kept in bounded histories. A detection newer than the
last pose waits (bounded) for the next pose sample, since telemetry often trails the
camera by a frame; one older than the history, or further ahead than
`max_future_us`, is rejected and counted by reason, and so is a duplicated frame (the
same time stamp and object again), so links that duplicate packets do not make one
detection count twice downstream.

Frames: BODY_FRD uses q_sensor (body -> local NED) when set, else the interpolated
ATTITUDE; LOCAL_OFFSET_NED is an offset from the drone in local axes (no rotation, the
yaw-uncertainty term still applies); LOCAL_NED is already a local position (covariance
is the reported sensor std alone). Covariance: see perception.geometry.body_to_local.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from droneswarm.errors import ConfigError
from droneswarm.mavlink.events import DetectionEvent, Observation
from droneswarm.rotations import euler_to_quat_wxyz as _euler_to_quat
from droneswarm.rotations import quat_yaw_rad as quat_yaw_rad
from droneswarm.rotations import wrap_pi as _wrap

TARGET_OBS_FRAME_LOCAL_NED = 0
TARGET_OBS_FRAME_BODY_FRD = 1
TARGET_OBS_FRAME_LOCAL_OFFSET_NED = 2
_FRAMES = (TARGET_OBS_FRAME_LOCAL_NED, TARGET_OBS_FRAME_BODY_FRD, TARGET_OBS_FRAME_LOCAL_OFFSET_NED)

log = logging.getLogger(__name__)
_SEEN_MAX = 512  # recent detection keys remembered to drop duplicated frames


@dataclass(frozen=True, slots=True)
class ObservationConfig:
    """Noise model and buffers for turning detections into observations."""

    odometry_std_m: float = 0.1  # per axis, of the drone's local position
    yaw_std_rad: float = 0.02  # of the drone's heading
    default_pos_std_m: tuple[float, float, float] = (0.3, 0.3, 0.5)  # when the sender gives 0
    history_len: int = 256  # pose / attitude samples kept (25 s at 10 Hz)
    max_future_us: int = 1_000_000  # wait at most this far ahead of the last pose
    max_pending: int = 64  # detections waiting for a pose
    # LANDING_TARGET carries no std: std_i = base_i + per_m * range
    landing_target_base_std_m: tuple[float, float, float] = (0.2, 0.2, 0.3)
    landing_target_std_per_m: float = 0.02

    def __post_init__(self) -> None:
        checks = {
            "odometry_std_m": self.odometry_std_m >= 0,
            "yaw_std_rad": self.yaw_std_rad >= 0,
            "history_len": self.history_len >= 2,
            "max_future_us": self.max_future_us >= 0,
            "max_pending": self.max_pending >= 1,
            "default_pos_std_m": len(self.default_pos_std_m) == 3
            and all(v > 0 for v in self.default_pos_std_m),
            "landing_target_base_std_m": len(self.landing_target_base_std_m) == 3
            and all(v >= 0 for v in self.landing_target_base_std_m),
            "landing_target_std_per_m": self.landing_target_std_per_m >= 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(
                    f"ObservationConfig.{name} is out of range: {getattr(self, name)!r}"
                )


@dataclass(slots=True)
class RejectCounts:
    """Detections that did not become observations, by reason."""

    by_reason: dict[str, int] = field(default_factory=dict)

    def add(self, reason: str) -> None:
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())


def euler_to_quat_wxyz(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """(4,) body FRD -> local NED from ZYX Euler angles (as ATTITUDE reports them)."""
    return np.array(_euler_to_quat(roll_rad, pitch_rad, yaw_rad))


def local_from_body(
    position_m: np.ndarray,
    pos_std_m: np.ndarray,
    q_local_from_body_wxyz: tuple[float, ...] | np.ndarray,
    drone_position_local_m: np.ndarray,
    drone_var_m2: float,
    yaw_std_rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """perception.geometry.body_to_local with drone_cov = drone_var_m2 * I, unchecked.

    position_m (3,), pos_std_m (3,), q (4,) unit (w, x, y, z) body -> local,
    drone_position_local_m (3,) -> ((3,) position_local_m, (3,3) cov_m2).
    """
    pos, cov = _local_from_body(
        tuple(np.asarray(position_m, dtype=float).tolist()),
        tuple(np.asarray(pos_std_m, dtype=float).tolist()),
        tuple(float(v) for v in q_local_from_body_wxyz),
        tuple(np.asarray(drone_position_local_m, dtype=float).tolist()),
        drone_var_m2,
        yaw_std_rad,
    )
    return np.array(pos), np.array(cov)


F3 = tuple[float, float, float]


def _local_from_body(
    p: tuple[float, ...],
    std: tuple[float, ...],
    q: tuple[float, ...],
    d: tuple[float, ...],
    var: float,
    yaw_std: float,
) -> tuple[F3, tuple[F3, F3, F3]]:
    """The arithmetic of local_from_body on plain floats (3x3 products written out)."""
    w, x, y, z = q
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    px, py, pz = p
    a, b, c = std[0] * std[0], std[1] * std[1], std[2] * std[2]
    rx = r00 * px + r01 * py + r02 * pz  # R p
    ry = r10 * px + r11 * py + r12 * pz
    rz = r20 * px + r21 * py + r22 * pz
    yv = yaw_std * yaw_std
    jx, jy = -ry, rx  # e_z x (R p)
    c00 = r00 * r00 * a + r01 * r01 * b + r02 * r02 * c + var + yv * jx * jx
    c01 = r00 * r10 * a + r01 * r11 * b + r02 * r12 * c + yv * jx * jy
    c02 = r00 * r20 * a + r01 * r21 * b + r02 * r22 * c
    c11 = r10 * r10 * a + r11 * r11 * b + r12 * r12 * c + var + yv * jy * jy
    c12 = r10 * r20 * a + r11 * r21 * b + r12 * r22 * c
    c22 = r20 * r20 * a + r21 * r21 * b + r22 * r22 * c + var
    pos = (d[0] + rx, d[1] + ry, d[2] + rz)
    return pos, ((c00, c01, c02), (c01, c11, c12), (c02, c12, c22))


def _finite(values: Any) -> bool:
    return all(map(math.isfinite, values))


class _History:
    """Time-ordered (time_us, values) samples, bounded.

    A sample not newer than the last (a duplicated or reordered frame) is dropped; one more
    than REBOOT_US older means the vehicle's clock restarted: the history starts over.
    """

    REBOOT_US = 2_000_000

    def __init__(self, maxlen: int) -> None:
        self.times: deque[int] = deque(maxlen=maxlen)
        self.values: deque[tuple[float, ...]] = deque(maxlen=maxlen)
        self.resets = 0

    def add(self, time_us: int, values: tuple[float, ...]) -> bool:
        if self.times and time_us <= self.times[-1]:
            if self.times[-1] - time_us <= self.REBOOT_US:
                return False
            self.times.clear()
            self.values.clear()
            self.resets += 1
        self.times.append(time_us)
        self.values.append(values)
        return True

    @property
    def last_us(self) -> int | None:
        return self.times[-1] if self.times else None

    def bracket(self, t_us: int) -> tuple[list[int], list[tuple[float, ...]]] | None:
        """The one or two samples around t_us, or None when t_us is outside the history."""
        times = self.times
        if not times or t_us < times[0] or t_us > times[-1]:
            return None
        n = len(times)
        if n >= 2 and t_us > times[-2]:  # the usual case: between the last two samples
            i = n - 1
        else:
            i = bisect.bisect_left(times, t_us)
        if times[i] == t_us:
            return [t_us], [self.values[i]]
        return [times[i - 1], times[i]], [self.values[i - 1], self.values[i]]


class ObservationBuilder:
    """Per-drone: pose history in, numbered Observations out (via `emit`)."""

    def __init__(
        self,
        sysid: int,
        config: ObservationConfig,
        emit: Callable[[Observation], None],
    ) -> None:
        self.sysid = sysid
        self.config = config
        self._emit = emit
        self._poses = _History(config.history_len)  # (x, y, z)
        self._attitudes = _History(config.history_len)  # (roll, pitch, yaw)
        self._pending: deque[DetectionEvent] = deque()
        self._seen: set[tuple[int, int, str]] = set()
        self._seen_order: deque[tuple[int, int, str]] = deque()
        self.next_seq = 0
        self.rejected = RejectCounts()
        self._odo_var = config.odometry_std_m**2
        self._default_std = tuple(float(v) for v in config.default_pos_std_m)

    @property
    def time_resets(self) -> int:
        return self._poses.resets

    # ---- inputs -------------------------------------------------------------------------
    def add_pose(self, time_us: int, x_m: float, y_m: float, z_m: float) -> None:
        if not self._poses.add(time_us, (x_m, y_m, z_m)):
            return
        if self._pending:
            self._flush_pending(time_us)

    def add_attitude(self, time_us: int, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        self._attitudes.add(time_us, (roll_rad, pitch_rad, yaw_rad))

    def add_detection(self, det: DetectionEvent) -> None:
        """Convert now if the pose at det.time_us is known, else wait for the next pose.

        A detection already seen (same time and object: a duplicated frame) is counted as
        "duplicate" and dropped, so one detection never becomes two observations.
        """
        key = (det.time_us, det.object_id, det.kind)
        if key in self._seen:
            self.rejected.add("duplicate")
            return
        self._seen.add(key)
        self._seen_order.append(key)
        if len(self._seen_order) > _SEEN_MAX:
            self._seen.discard(self._seen_order.popleft())
        if det.frame not in _FRAMES:
            self.rejected.add("bad_frame")
            return
        last = self._poses.last_us
        if last is None:
            self.rejected.add("no_pose")
            return
        if det.time_us > last:
            if det.time_us - last > self.config.max_future_us:
                self.rejected.add("future")
                return
            if len(self._pending) >= self.config.max_pending:
                self._pending.popleft()
                self.rejected.add("pending_overflow")
            self._pending.append(det)
            return
        self._convert(det)

    def _flush_pending(self, last_us: int) -> None:
        while self._pending and self._pending[0].time_us <= last_us:
            self._convert(self._pending.popleft())

    # ---- conversion ---------------------------------------------------------------------
    def _convert(self, det: DetectionEvent) -> None:
        pose = self._poses.bracket(det.time_us)
        if pose is None:
            self.rejected.add("before_history")
            return
        times, values = pose
        if len(times) == 1:
            drone = values[0]
        else:
            f = (det.time_us - times[0]) / (times[1] - times[0])
            (x0, y0, z0), (x1, y1, z1) = values
            drone = (x0 + f * (x1 - x0), y0 + f * (y1 - y0), z0 + f * (z1 - z0))
        q, yaw = self._orientation(det)
        if q is None:
            self.rejected.add("no_attitude")
            return
        std = tuple(det.pos_std_m.tolist())
        if not _finite(std) or not max(std) > 0.0:
            std = self._default_std
        position = tuple(det.position_m.tolist())
        if not (_finite(position) and _finite(q)) or min(std) < 0.0:
            self.rejected.add("bad_value")
            log.warning("sysid %d: detection of %d has bad values", self.sysid, det.object_id)
            return
        if det.frame == TARGET_OBS_FRAME_LOCAL_NED:
            cov: Any = ((std[0] ** 2, 0.0, 0.0), (0.0, std[1] ** 2, 0.0), (0.0, 0.0, std[2] ** 2))
        else:
            position, cov = _local_from_body(
                position, std, q, drone, self._odo_var, self.config.yaw_std_rad
            )
        obs = Observation(
            source=self.sysid,
            seq=self.next_seq,
            time_us=det.time_us,
            kind=det.kind,
            object_id=det.object_id,
            position_local_m=np.array(position),
            cov_m2=np.array(cov),
            drone_position_local_m=np.array(drone),
            drone_yaw_rad=yaw,
        )
        self.next_seq += 1
        self._emit(obs)

    def _orientation(self, det: DetectionEvent) -> tuple[tuple[float, ...] | None, float]:
        """(q local_from_frame (w, x, y, z), drone yaw) for the detection's frame and time."""
        if det.frame == TARGET_OBS_FRAME_BODY_FRD:
            w, x, y, z = det.q_sensor_wxyz.tolist()
            n2 = w * w + x * x + y * y + z * z
            if n2 > 0.0:
                n = math.sqrt(n2)
                w, x, y, z = w / n, x / n, y / n, z / n
                return (w, x, y, z), math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            att = self._attitude_at(det.time_us)
            if att is None:
                return None, math.nan
            return _euler_to_quat(*att), att[2]
        att = self._attitude_at(det.time_us)
        return (1.0, 0.0, 0.0, 0.0), (att[2] if att is not None else math.nan)

    def _attitude_at(self, t_us: int) -> tuple[float, float, float] | None:
        br = self._attitudes.bracket(t_us)
        if br is None:  # outside: use the nearest sample within 0.5 s
            a = self._attitudes
            if not a.times:
                return None
            i = 0 if t_us < a.times[0] else len(a.times) - 1
            if abs(a.times[i] - t_us) > 500_000:
                return None
            r, p, y = a.values[i]
            return r, p, y
        times, values = br
        if len(times) == 1:
            r, p, y = values[0]
            return r, p, y
        f = (t_us - times[0]) / (times[1] - times[0])
        (r0, p0, y0), (r1, p1, y1) = values
        yaw = _wrap(y0 + f * _wrap(y1 - y0))  # along the shorter arc
        return r0 + f * (r1 - r0), p0 + f * (p1 - p0), yaw
