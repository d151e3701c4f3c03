"""Detections (TARGET_RELATIVE, LANDING_TARGET) -> Observations in the drone's local NED frame.

Why here: the vehicle reports a detection in its body (or an offset) frame at its capture
time; fusion wants the tag's position in the drone's local frame with a covariance. This
module holds the pose history the conversion needs and the bookkeeping around it; the
math is droneswarm.perception.geometry's (body_to_local, interpolate_position,
interpolate_yaw), shared with the companion-computer side.

Pose at the detection time: linear interpolation of LOCAL_POSITION_NED samples (yaw and
attitude from ATTITUDE samples) kept in bounded histories. A detection newer than the
last pose waits (bounded) for the next pose sample, since telemetry often trails the
camera by a frame; one older than the history, or further ahead than
`max_future_us`, is rejected and counted by reason.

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

import numpy as np

from droneswarm.mavlink.events import DetectionEvent, Observation
from droneswarm.perception import geometry
from droneswarm.perception.errors import PerceptionError

TARGET_OBS_FRAME_LOCAL_NED = 0
TARGET_OBS_FRAME_BODY_FRD = 1
TARGET_OBS_FRAME_LOCAL_OFFSET_NED = 2
_FRAMES = (TARGET_OBS_FRAME_LOCAL_NED, TARGET_OBS_FRAME_BODY_FRD, TARGET_OBS_FRAME_LOCAL_OFFSET_NED)

log = logging.getLogger(__name__)

_IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])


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
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_yaw_rad(q_wxyz: np.ndarray) -> float:
    w, x, y, z = q_wxyz
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class _History:
    """Time-ordered (time_us, values) samples, bounded; out-of-order samples are dropped."""

    def __init__(self, maxlen: int) -> None:
        self.times: deque[int] = deque(maxlen=maxlen)
        self.values: deque[tuple[float, ...]] = deque(maxlen=maxlen)

    def add(self, time_us: int, values: tuple[float, ...]) -> bool:
        if self.times and time_us <= self.times[-1]:
            return False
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
        self.next_seq = 0
        self.rejected = RejectCounts()
        odo = config.odometry_std_m**2
        self._drone_cov = np.diag([odo, odo, odo])

    # ---- inputs -------------------------------------------------------------------------
    def add_pose(self, time_us: int, x_m: float, y_m: float, z_m: float) -> None:
        if not self._poses.add(time_us, (x_m, y_m, z_m)):
            return
        if self._pending:
            self._flush_pending(time_us)

    def add_attitude(self, time_us: int, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        self._attitudes.add(time_us, (roll_rad, pitch_rad, yaw_rad))

    def add_detection(self, det: DetectionEvent) -> None:
        """Convert now if the pose at det.time_us is known, else wait for the next pose."""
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
        try:
            drone = geometry.interpolate_position(
                np.asarray(times, dtype=float), np.asarray(values, dtype=float), det.time_us
            )
            q, yaw = self._orientation(det)
            if q is None:
                self.rejected.add("no_attitude")
                return
            std = det.pos_std_m
            if not np.all(np.isfinite(std)) or not np.any(std > 0.0):
                std = np.asarray(self.config.default_pos_std_m, dtype=float)
            if det.frame == TARGET_OBS_FRAME_LOCAL_NED:
                position = np.asarray(det.position_m, dtype=float)
                if not np.all(np.isfinite(position)):
                    raise PerceptionError("position_m: not finite")
                cov = np.diag(std**2)
            else:
                position, cov = geometry.body_to_local(
                    det.position_m, std, q, drone, self._drone_cov, self.config.yaw_std_rad
                )
        except PerceptionError as exc:
            self.rejected.add("bad_value")
            log.warning("sysid %d: detection of %d rejected: %s", self.sysid, det.object_id, exc)
            return
        obs = Observation(
            source=self.sysid,
            seq=self.next_seq,
            time_us=det.time_us,
            kind=det.kind,
            object_id=det.object_id,
            position_local_m=position,
            cov_m2=cov,
            drone_position_local_m=drone,
            drone_yaw_rad=yaw,
        )
        self.next_seq += 1
        self._emit(obs)

    def _orientation(self, det: DetectionEvent) -> tuple[np.ndarray | None, float]:
        """(q local_from_frame, drone yaw) for the detection's frame at its time."""
        att = self._attitude_at(det.time_us)
        if det.frame == TARGET_OBS_FRAME_BODY_FRD:
            qs = det.q_sensor_wxyz
            if np.any(qs != 0.0):
                q = qs / np.linalg.norm(qs)
                return q, quat_yaw_rad(q)
            if att is None:
                return None, math.nan
            return euler_to_quat_wxyz(*att), att[2]
        yaw = att[2] if att is not None else math.nan
        return _IDENTITY_Q, yaw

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
        yaw = geometry.interpolate_yaw(np.asarray(times, float), np.array([y0, y1]), t_us)
        return r0 + f * (r1 - r0), p0 + f * (p1 - p0), yaw
