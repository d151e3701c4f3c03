"""LocalMap: one drone's keyframes, odometry edges and tag observations -> Submap.

Keyframes are picked from the odometry stream when the drone has moved
`keyframe_distance_m`, turned `keyframe_angle_rad` or waited `keyframe_interval_us` since
the last one. Each new keyframe gets an odometry edge from the previous one whose
covariance is either the growth of the autopilot's position covariance (when given) or
the configured drift per metre. A tag observation (its position in the drone's local NED
frame, as droneswarm.mavlink.events.Observation carries it) is attached to the keyframe
nearest in time and stored relative to it, in that keyframe's body frame. Looks at one
tag from the open (latest) keyframe are summarised into one observation when the keyframe
closes (the next keyframe starts, or `flush()`), so they ship at most one keyframe late.

Every change bumps `version`; `delta_since(v)` returns exactly the items added after v.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from droneswarm.mapping.config import MappingConfig
from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import inverse, yaw_pose
from droneswarm.mapping.submap import EdgeKind, Submap, check_covariance, check_pose

# Raw MAVLink 2 frame sizes this summarises (payload + 12 bytes of framing):
ODOMETRY_RAW_NBYTES = 40 + 40  # LOCAL_POSITION_NED (28) + ATTITUDE (28)
OBSERVATION_RAW_NBYTES = 71 + 12  # TARGET_RELATIVE (id 511)


@dataclass(frozen=True)
class _Counts:
    n_kf: int
    n_edge: int
    n_obs: int
    raw_nbytes: int


def _vec3(x: object, name: str) -> np.ndarray:
    v = np.asarray(x, dtype=float)
    if v.shape != (3,):
        raise MappingError(f"{name} must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise MappingError(f"{name} is not finite: {v}")
    return v


def _xyz(position_local_m: object, drone_id: int) -> tuple[float, float, float]:
    """A finite (3,) position as floats; the common case (a float array, as the adapters
    emit) without building a new array, anything else through _vec3's checks."""
    if (isinstance(position_local_m, np.ndarray) and position_local_m.shape == (3,)
            and position_local_m.dtype == np.float64):
        x, y, z = position_local_m.tolist()
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            return x, y, z
    v = _vec3(position_local_m, f"drone {drone_id} odometry position_local_m")
    return float(v[0]), float(v[1]), float(v[2])


class LocalMap:
    """Keyframe graph of one drone in its own local NED frame (see module docstring)."""

    def __init__(self, drone_id: int, config: MappingConfig | None = None) -> None:
        if not 0 <= int(drone_id) <= 0xFFFF:
            raise MappingError(f"drone_id must be in 0..65535, got {drone_id}")
        self.drone_id = int(drone_id)
        self.config = config or MappingConfig()
        self._kf_t: list[int] = []
        self._kf_pose: list[np.ndarray] = []
        self._kf_cov: list[np.ndarray | None] = []
        self._kf_inv: np.ndarray | None = None  # inverse of the latest keyframe pose
        self._kf_last = (0.0, 0.0, 0.0, 1.0, 0.0)  # its x, y, z, cos and sin of yaw
        self._e_kind: list[int] = []
        self._e_from: list[int] = []
        self._e_to_drone: list[int] = []
        self._e_to: list[int] = []
        self._e_rel: list[np.ndarray] = []
        self._e_cov: list[np.ndarray] = []
        self._o_kf: list[int] = []
        self._o_tag: list[int] = []
        self._o_pos: list[np.ndarray] = []
        self._o_cov: list[np.ndarray] = []
        self._pending: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._raw_nbytes = 0
        self._last_time_us: int | None = None
        self._history: list[_Counts] = [_Counts(0, 0, 0, 0)]  # index = version

    # -- state --
    @property
    def version(self) -> int:
        return len(self._history) - 1

    @property
    def n_keyframes(self) -> int:
        return len(self._kf_t)

    @property
    def raw_nbytes(self) -> int:
        """Bytes of raw telemetry and detections fed in so far."""
        return self._raw_nbytes

    def keyframe_pose(self, index: int) -> np.ndarray:
        """(4, 4) local pose of keyframe `index`."""
        return self._kf_pose[index].copy()

    def _commit(self) -> None:
        self._history.append(_Counts(len(self._kf_t), len(self._e_kind), len(self._o_kf),
                                     self._raw_nbytes))

    # -- inputs --
    def add_odometry(self, time_us: int, position_local_m: np.ndarray, yaw_rad: float,
                     cov_m2: np.ndarray | None = None) -> bool:
        """Feed one odometry sample; True when it became a keyframe.

        position_local_m (3,) local NED; yaw_rad; cov_m2 (3, 3) the autopilot's position
        covariance (grows with drift) or None to use the configured drift per metre.
        """
        if self._last_time_us is not None and time_us < self._last_time_us:
            raise MappingError(f"drone {self.drone_id} odometry at {time_us} us goes back in "
                               f"time (last {self._last_time_us} us)")
        x, y, z = _xyz(position_local_m, self.drone_id)
        if not math.isfinite(yaw_rad):
            raise MappingError(f"drone {self.drone_id} odometry yaw_rad is not finite")
        cov = None if cov_m2 is None else check_covariance(
            cov_m2, 3, f"drone {self.drone_id} odometry at {time_us} us")
        self._last_time_us = int(time_us)
        self._raw_nbytes += ODOMETRY_RAW_NBYTES
        c_yaw, s_yaw = math.cos(yaw_rad), math.sin(yaw_rad)
        if self._kf_t and not self._is_keyframe(int(time_us), x, y, z, c_yaw, s_yaw):
            return False
        pose = yaw_pose(np.array((x, y, z)), yaw_rad)
        if self._kf_t:
            self._flush_pending()
            self._add_odometry_edge(pose, cov)
        self._kf_t.append(int(time_us))
        self._kf_pose.append(pose)
        self._kf_cov.append(cov)
        self._kf_inv = inverse(pose)
        self._kf_last = (x, y, z, c_yaw, s_yaw)
        self._commit()
        return True

    def _is_keyframe(self, time_us: int, x: float, y: float, z: float, c_yaw: float,
                     s_yaw: float) -> bool:
        """Moved, turned or waited enough since the last keyframe: scalar math, since
        every odometry sample of every drone passes here on the event loop (a yaw-only
        keyframe pose: the distance is |p - p_kf|, the turn atan2 of the relative yaw's
        sine and cosine)."""
        c = self.config
        kx, ky, kz, kc, ks = self._kf_last
        turned = abs(math.atan2(kc * s_yaw - ks * c_yaw, kc * c_yaw + ks * s_yaw))
        return (math.hypot(x - kx, y - ky, z - kz) >= c.keyframe_distance_m
                or turned >= c.keyframe_angle_rad
                or time_us - self._kf_t[-1] >= c.keyframe_interval_us)

    def _add_odometry_edge(self, pose: np.ndarray, cov: np.ndarray | None) -> None:
        c = self.config
        prev = self._kf_pose[-1]
        assert self._kf_inv is not None
        rel = self._kf_inv @ pose
        dist_m = float(np.linalg.norm(rel[:3, 3]))
        sig_m = max(c.odom_min_sigma_m, c.odom_sigma_m_per_m * dist_m)
        sig_rad = max(c.odom_min_sigma_rad, c.odom_sigma_rad_per_m * dist_m)
        trans = np.eye(3) * sig_m**2
        prev_cov = self._kf_cov[-1]
        if cov is not None and prev_cov is not None:
            # growth of the position covariance, rotated into the previous keyframe's frame
            w, v = np.linalg.eigh(cov - prev_cov)
            grown = (v * np.maximum(w, c.odom_min_sigma_m**2)) @ v.T
            r = prev[:3, :3]
            trans = r.T @ grown @ r
        full = np.zeros((6, 6))
        full[:3, :3] = np.diag([c.tilt_sigma_rad**2, c.tilt_sigma_rad**2, sig_rad**2])
        full[3:, 3:] = 0.5 * (trans + trans.T)
        k = len(self._kf_t) - 1
        self._append_edge(EdgeKind.ODOMETRY, k, self.drone_id, k + 1, rel, full)

    def _append_edge(self, kind: EdgeKind, a: int, td: int, b: int, rel: np.ndarray,
                     cov: np.ndarray) -> None:
        self._e_kind.append(int(kind))
        self._e_from.append(a)
        self._e_to_drone.append(td)
        self._e_to.append(b)
        self._e_rel.append(rel)
        self._e_cov.append(cov)

    def add_observation(self, time_us: int, tag_id: int, position_local_m: np.ndarray,
                        cov_m2: np.ndarray) -> int:
        """Attach a tag observation to the keyframe nearest in time; returns that index.

        position_local_m (3,): the tag in the drone's local NED frame; cov_m2 (3, 3).
        """
        item = f"drone {self.drone_id} observation of tag {tag_id} at {time_us} us"
        if not self._kf_t:
            raise MappingError(f"{item}: no keyframe yet (feed odometry first)")
        if not 0 <= int(tag_id) <= 0xFFFFFFFF:
            raise MappingError(f"{item}: tag_id out of range")
        p = _vec3(position_local_m, f"{item} position_local_m")
        cov = check_covariance(cov_m2, 3, item)
        k = self._nearest_keyframe(int(time_us))
        kf = self._kf_pose[k]
        r = kf[:3, :3]
        pos_kf, cov_kf = r.T @ (p - kf[:3, 3]), r.T @ cov @ r
        self._raw_nbytes += OBSERVATION_RAW_NBYTES
        if k == len(self._kf_t) - 1:  # the open keyframe: summarise until it closes
            self._pending.setdefault(int(tag_id), []).append((pos_kf, cov_kf))
            return k
        self._append_obs(k, int(tag_id), pos_kf, cov_kf)
        self._commit()
        return k

    def _nearest_keyframe(self, time_us: int) -> int:
        """The keyframe nearest in time, the first of equals on a tie (what an argmin over
        |times - time_us| picks), by bisection: O(log n) per observation, not O(n)."""
        times = self._kf_t
        i = bisect.bisect_left(times, time_us)
        if i == len(times):
            i -= 1
        if i > 0 and time_us - times[i - 1] <= times[i] - time_us:
            i -= 1
        return bisect.bisect_left(times, times[i])  # the first keyframe at that time

    def _append_obs(self, k: int, tag: int, pos_kf: np.ndarray, cov_kf: np.ndarray) -> None:
        self._o_kf.append(k)
        self._o_tag.append(tag)
        self._o_pos.append(pos_kf)
        self._o_cov.append(cov_kf)

    def _flush_pending(self) -> None:
        """One observation per tag for the keyframe that just closed.

        Mean: information-weighted. Covariance: equal-weight covariance intersection,
        n (sum C_i^-1)^-1, because repeated looks from one keyframe share its pose error
        and are not independent (no information is invented by looking again).
        """
        k = len(self._kf_t) - 1
        for tag in sorted(self._pending):
            obs = self._pending[tag]
            info = [np.linalg.inv(c) for _, c in obs]
            total = np.sum(info, axis=0)
            mean = np.linalg.solve(total, np.sum([i @ p for i, (p, _) in
                                                  zip(info, obs, strict=True)], axis=0))
            cov = len(obs) * np.linalg.inv(total)
            self._append_obs(k, tag, mean, 0.5 * (cov + cov.T))
        self._pending.clear()

    def flush(self) -> None:
        """Close the open keyframe's observations now (e.g. at the end of a flight)."""
        if self._pending:
            self._flush_pending()
            self._commit()

    def add_loop_closure(self, from_kf: int, to_drone: int, to_kf: int, rel: np.ndarray,
                         cov: np.ndarray) -> None:
        """A place-recognition constraint: rel (4, 4) = from^-1 to, cov (6, 6) GTSAM order.

        to_drone may be this drone (intra-robot closure) or another one (inter-robot).
        """
        item = f"drone {self.drone_id} closure {from_kf} -> ({to_drone}, {to_kf})"
        n = len(self._kf_t)
        if not 0 <= from_kf < n or (to_drone == self.drone_id and not 0 <= to_kf < n):
            raise MappingError(f"{item}: keyframe does not exist (have 0..{n - 1})")
        if to_kf < 0 or to_drone < 0:
            raise MappingError(f"{item}: negative key")
        t = np.asarray(rel, dtype=float)
        check_pose(t, 3, item)
        c = check_covariance(cov, 6, item)
        self._append_edge(EdgeKind.CLOSURE, int(from_kf), int(to_drone), int(to_kf), t, c)
        self._commit()

    # -- outputs --
    def submap(self) -> Submap:
        """The full submap at the current version."""
        return self._slice(_Counts(0, 0, 0, 0), 0)

    def view(self) -> LocalMapView:
        """The current version, frozen in O(1): its submap can be built later, in another
        thread, while this map keeps growing (its lists are only ever appended to)."""
        return LocalMapView(self, self.version)

    def delta_since(self, version: int) -> Submap:
        """Items added after `version` (base_version = version); version 0 = full."""
        if not 0 <= version <= self.version:
            raise MappingError(f"drone {self.drone_id}: no version {version} "
                               f"(current {self.version})")
        if self.version == 0:
            raise MappingError(f"drone {self.drone_id}: nothing mapped yet")
        return self._slice(self._history[version], version)

    def _slice(self, at: _Counts, base: int, version: int | None = None) -> Submap:
        v = self.version if version is None else version
        if v == 0:
            raise MappingError(f"drone {self.drone_id}: nothing mapped yet")
        end = self._history[v]
        k, e, o = at.n_kf, at.n_edge, at.n_obs
        k1, e1, o1 = end.n_kf, end.n_edge, end.n_obs
        return Submap(
            drone_id=self.drone_id, version=v, base_version=base, dim=3,
            kf_start=k, kf_times_us=np.array(self._kf_t[k:k1], np.int64),
            kf_poses=np.array(self._kf_pose[k:k1]).reshape(-1, 4, 4),
            edge_kind=np.array(self._e_kind[e:e1]), edge_from=np.array(self._e_from[e:e1]),
            edge_to_drone=np.array(self._e_to_drone[e:e1]), edge_to=np.array(self._e_to[e:e1]),
            edge_rel=np.array(self._e_rel[e:e1]).reshape(-1, 4, 4),
            edge_cov=np.array(self._e_cov[e:e1]).reshape(-1, 6, 6),
            obs_kf=np.array(self._o_kf[o:o1]), obs_tag=np.array(self._o_tag[o:o1]),
            obs_pos_m=np.array(self._o_pos[o:o1]).reshape(-1, 3),
            obs_cov_m2=np.array(self._o_cov[o:o1]).reshape(-1, 3, 3),
            raw_nbytes=end.raw_nbytes - at.raw_nbytes,
        )


class LocalMapView:
    """One version of a LocalMap, taken in O(1); `submap()` builds (and validates) it."""

    def __init__(self, local_map: LocalMap, version: int) -> None:
        self._map = local_map
        self.version = version
        self.drone_id = local_map.drone_id

    def submap(self) -> Submap:
        return self._map._slice(_Counts(0, 0, 0, 0), 0, self.version)
