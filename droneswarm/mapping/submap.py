"""Submap: the compact summary one drone ships, validated on construction.

A Submap holds a contiguous run of keyframes (local-frame poses and times), the edges
leaving them (odometry to the next keyframe, loop closures to own or other drones'
keyframes) and tag observations expressed in a keyframe's body frame. `base_version == 0`
means a full submap (keyframes from 0); otherwise it is a delta that extends the
holder's copy at exactly `base_version`. Items are append-only, so a delta never edits
what an earlier version already carried.

Covariances follow GTSAM's tangent order: Pose3 [rx, ry, rz, x, y, z] (6, 6) in the
`from` keyframe's body frame, Pose2 [x, y, theta] (3, 3); observations (3, 3) in m^2.
Binary form: droneswarm.mapping.codec (`to_bytes` / `from_bytes` here delegate to it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from droneswarm.mapping.errors import MappingError


class EdgeKind(IntEnum):
    """What an edge is: odometry, or a loop closure (to own or other drones' keyframes).

    Odometry joins consecutive own keyframes, or a keyframe to another drone's (an
    inter-robot odometry edge: one trajectory handed over between drones); the merge
    trusts odometry like a drone's own, and verifies every closure.
    """

    ODOMETRY = 0
    CLOSURE = 1


def dof_of(dim: int) -> int:
    """Tangent dimension of a pose: 3 for Pose2, 6 for Pose3."""
    return 3 if dim == 2 else 6


def check_covariance(cov: np.ndarray, n: int, item: str) -> np.ndarray:
    """Return cov as float (n, n) if finite, symmetric and positive definite, else raise."""
    c = np.asarray(cov, dtype=float)
    if c.shape != (n, n):
        raise MappingError(f"{item}: covariance must be ({n}, {n}), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise MappingError(f"{item}: covariance is not finite")
    mag = np.abs(c)  # np.allclose(c, c.T, rtol=1e-5, atol=1e-12 max(1, |c|max)), inline:
    # every tag observation passes here on the event loop, and allclose costs 10x this
    if not np.all(np.abs(c - c.T) <= 1e-12 * max(1.0, float(mag.max())) + 1e-5 * mag.T):
        raise MappingError(f"{item}: covariance is not symmetric")
    try:
        np.linalg.cholesky(0.5 * (c + c.T))
    except np.linalg.LinAlgError:
        raise MappingError(f"{item}: covariance is not positive definite") from None
    return 0.5 * (c + c.T)


def covariances_ok(c: np.ndarray) -> bool:
    """check_covariance's tests on every matrix of c (n, d, d) at once: True when all pass
    (False says only that one may fail: check_covariance names it)."""
    if len(c) == 0:
        return True
    if not np.all(np.isfinite(c)):
        return False
    mag = np.abs(c)
    atol = 1e-12 * np.maximum(1.0, mag.max(axis=(1, 2)))[:, None, None]
    ct = np.swapaxes(c, 1, 2)
    if not np.all(np.abs(c - ct) <= atol + 1e-5 * np.swapaxes(mag, 1, 2)):
        return False
    try:
        np.linalg.cholesky(0.5 * (c + ct))
    except np.linalg.LinAlgError:
        return False
    return True


def poses_ok(t: np.ndarray, dim: int) -> bool:
    """check_pose's tests on every pose of t (n, 4, 4) at once (np.allclose written out:
    |a - b| <= atol + rtol |b|): True when all pass."""
    if len(t) == 0:
        return True
    if not np.all(np.isfinite(t)):
        return False
    r = t[:, :3, :3]
    eye = np.eye(3)
    if not np.all(np.abs(np.swapaxes(r, 1, 2) @ r - eye) <= 1e-6 + 1e-5 * eye):
        return False
    if np.any(np.linalg.det(r) < 0):
        return False
    last = np.array([0.0, 0.0, 0.0, 1.0])
    if not np.all(np.abs(t[:, 3] - last) <= 1e-8 + 1e-5 * last):
        return False
    if dim == 2 and (np.any(np.abs(t[:, 2, 3]) > 1e-9)
                     or not np.all(np.abs(r[:, 2] - eye[2]) <= 1e-9 + 1e-5 * eye[2])):
        return False
    return True


def check_pose(t: np.ndarray, dim: int, item: str) -> None:
    """Raise unless t is a finite (4, 4) rigid transform (planar when dim == 2)."""
    if t.shape != (4, 4):
        raise MappingError(f"{item}: pose must be (4, 4), got {t.shape}")
    if not np.all(np.isfinite(t)):
        raise MappingError(f"{item}: pose is not finite (NaN or inf)")
    r = t[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise MappingError(f"{item}: pose rotation is not orthonormal")
    if not np.allclose(t[3], [0, 0, 0, 1]):
        raise MappingError(f"{item}: pose last row must be [0, 0, 0, 1]")
    if dim == 2 and (abs(t[2, 3]) > 1e-9 or not np.allclose(r[2], [0, 0, 1], atol=1e-9)):
        raise MappingError(f"{item}: a 2D pose must be planar (z = 0, rotation about z)")


def _arr(x: object, dtype: type, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    a: np.ndarray = np.asarray(x, dtype=dtype)
    if a.size == 0:
        a = a.reshape((0, *shape_tail))
    if a.shape[1:] != shape_tail:
        raise MappingError(f"Submap.{name} must be (n, {', '.join(map(str, shape_tail))})"
                           f"{'' if shape_tail else ' '}, got {a.shape}")
    return a


@dataclass(frozen=True, eq=False)
class Submap:
    """One drone's keyframes, edges and observations at `version` (see module docstring).

    kf_times_us (n,), kf_poses (n, 4, 4) local frame; edge_* (m,): kind, from (own keyframe
    index), to_drone, to (keyframe index of to_drone), rel (m, 4, 4) = from^-1 to,
    cov (m, dof, dof); obs_* (k,): kf index, tag id, pos_m (k, 3) in the keyframe's body
    frame, cov_m2 (k, 3, 3). raw_nbytes: raw telemetry + detection bytes summarised.
    """

    drone_id: int
    version: int
    base_version: int = 0
    dim: int = 3
    kf_start: int = 0
    kf_times_us: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    kf_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    edge_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    edge_from: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    edge_to_drone: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    edge_to: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    edge_rel: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    edge_cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    obs_kf: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    obs_tag: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    obs_pos_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    obs_cov_m2: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    raw_nbytes: int = 0

    def __post_init__(self) -> None:
        self._normalise()
        self.validate()

    # -- construction helpers --
    def _normalise(self) -> None:
        if self.dim not in (2, 3):
            raise MappingError(f"Submap.dim must be 2 or 3, got {self.dim}")
        dof = dof_of(self.dim)
        set_ = object.__setattr__
        set_(self, "kf_times_us", _arr(self.kf_times_us, np.int64, (), "kf_times_us"))
        set_(self, "kf_poses", _arr(self.kf_poses, float, (4, 4), "kf_poses"))
        for name in ("edge_kind", "edge_from", "edge_to_drone", "edge_to", "obs_kf", "obs_tag"):
            set_(self, name, _arr(getattr(self, name), np.int64, (), name))
        set_(self, "edge_rel", _arr(self.edge_rel, float, (4, 4), "edge_rel"))
        cov = np.zeros((0, dof, dof)) if self.edge_cov.size == 0 else self.edge_cov
        set_(self, "edge_cov", _arr(cov, float, (dof, dof), "edge_cov"))
        set_(self, "obs_pos_m", _arr(self.obs_pos_m, float, (3,), "obs_pos_m"))
        set_(self, "obs_cov_m2", _arr(self.obs_cov_m2, float, (3, 3), "obs_cov_m2"))
        for a in (self.kf_times_us, self.kf_poses, self.edge_kind, self.edge_from,
                  self.edge_to_drone, self.edge_to, self.edge_rel, self.edge_cov, self.obs_kf,
                  self.obs_tag, self.obs_pos_m, self.obs_cov_m2):
            a.setflags(write=False)

    @property
    def name(self) -> str:
        kind = "full" if self.base_version == 0 else f"delta from v{self.base_version}"
        return f"drone {self.drone_id} submap v{self.version} ({kind})"

    @property
    def n_keyframes(self) -> int:
        return int(len(self.kf_times_us))

    @property
    def kf_end(self) -> int:
        """One past the last keyframe index this submap's holder has after applying it."""
        return self.kf_start + self.n_keyframes

    def validate(self) -> None:
        """Raise MappingError naming the first bad item (shapes, NaN, non-PD, bad keys)."""
        nm = self.name
        if self.drone_id < 0 or self.drone_id > 0xFFFF:
            raise MappingError(f"{nm}: drone_id must be in 0..65535")
        if self.version < 1 or not 0 <= self.base_version <= self.version:
            raise MappingError(f"{nm}: need 0 <= base_version <= version and version >= 1")
        if self.base_version == 0 and self.kf_start != 0:
            raise MappingError(f"{nm}: a full submap must start at keyframe 0")
        if self.kf_start < 0 or self.raw_nbytes < 0:
            raise MappingError(f"{nm}: kf_start and raw_nbytes must be >= 0")
        n = self.n_keyframes
        if self.kf_poses.shape[0] != n:
            raise MappingError(f"{nm}: {n} keyframe times but {self.kf_poses.shape[0]} poses")
        if n > 1 and np.any(np.diff(self.kf_times_us) < 0):
            raise MappingError(f"{nm}: keyframe times must not decrease")
        if self._items_ok():
            return
        self._validate_items()

    def _items_ok(self) -> bool:
        """Every keyframe, edge and observation passes the checks of _validate_items, in
        whole-array form: a merge validates every drone's submap, whose items grow with
        the flight, and the per-item loop (kept to name the first bad item) cost a merge
        of the demo 80 ms per submap. False sends validation down the loop."""
        m, k, end = len(self.edge_kind), len(self.obs_kf), self.kf_end
        if any(len(a) != m for a in (self.edge_from, self.edge_to_drone, self.edge_to,
                                     self.edge_rel, self.edge_cov)):
            return False
        if any(len(a) != k for a in (self.obs_tag, self.obs_pos_m, self.obs_cov_m2)):
            return False
        if k and self.dim == 2:
            return False
        kind, a, td, b = self.edge_kind, self.edge_from, self.edge_to_drone, self.edge_to
        own = td == self.drone_id
        odo = kind == EdgeKind.ODOMETRY
        if m and not (np.all(odo | (kind == EdgeKind.CLOSURE)) and np.all((a >= 0) & (a < end))
                      and np.all((b >= 0) & (td >= 0)) and np.all(~own | (b < end))
                      and np.all(~(odo & own) | (b == a + 1)) and np.all(~own | (a != b))):
            return False
        if k and not (np.all((self.obs_kf >= 0) & (self.obs_kf < end))
                      and np.all((self.obs_tag >= 0) & (self.obs_tag <= 0xFFFFFFFF))
                      and np.all(np.isfinite(self.obs_pos_m))):
            return False
        return (poses_ok(self.kf_poses, self.dim) and poses_ok(self.edge_rel, self.dim)
                and covariances_ok(self.edge_cov) and covariances_ok(self.obs_cov_m2))

    def _validate_items(self) -> None:
        """The per-item checks, in order: raise MappingError naming the first bad one."""
        nm = self.name
        n = self.n_keyframes
        for i in range(n):
            check_pose(self.kf_poses[i], self.dim, f"{nm} keyframe {self.kf_start + i}")
        m = len(self.edge_kind)
        for arr, name in ((self.edge_from, "edge_from"), (self.edge_to_drone, "edge_to_drone"),
                          (self.edge_to, "edge_to"), (self.edge_rel, "edge_rel"),
                          (self.edge_cov, "edge_cov")):
            if len(arr) != m:
                raise MappingError(f"{nm}: {m} edges but {len(arr)} entries in {name}")
        dof = dof_of(self.dim)
        end = self.kf_end
        for j in range(m):
            item = f"{nm} edge {j}"
            kind, a, td, b = (int(self.edge_kind[j]), int(self.edge_from[j]),
                              int(self.edge_to_drone[j]), int(self.edge_to[j]))
            if kind not in (EdgeKind.ODOMETRY, EdgeKind.CLOSURE):
                raise MappingError(f"{item}: unknown edge kind {kind}")
            if not 0 <= a < end:
                raise MappingError(f"{item}: from keyframe {a} does not exist "
                                   f"(drone {self.drone_id} has keyframes 0..{end - 1})")
            if b < 0 or td < 0:
                raise MappingError(f"{item}: to key ({td}, {b}) is negative")
            if td == self.drone_id and not b < end:
                raise MappingError(f"{item}: to keyframe {b} does not exist "
                                   f"(drone {self.drone_id} has keyframes 0..{end - 1})")
            if kind == EdgeKind.ODOMETRY and td == self.drone_id and b != a + 1:
                raise MappingError(f"{item}: odometry within a drone must join keyframe k to "
                                   f"k + 1, got {a} -> ({td}, {b})")
            if td == self.drone_id and a == b:
                raise MappingError(f"{item}: an edge from keyframe {a} to itself")
            check_pose(self.edge_rel[j], self.dim, item)
            check_covariance(self.edge_cov[j], dof, item)
        k = len(self.obs_kf)
        for arr, name in ((self.obs_tag, "obs_tag"), (self.obs_pos_m, "obs_pos_m"),
                          (self.obs_cov_m2, "obs_cov_m2")):
            if len(arr) != k:
                raise MappingError(f"{nm}: {k} observations but {len(arr)} entries in {name}")
        if k and self.dim == 2:
            raise MappingError(f"{nm}: tag observations need a 3D submap")
        for j in range(k):
            item = f"{nm} observation {j} (tag {int(self.obs_tag[j])})"
            if not 0 <= int(self.obs_kf[j]) < end:
                raise MappingError(f"{item}: keyframe {int(self.obs_kf[j])} does not exist")
            if int(self.obs_tag[j]) < 0 or int(self.obs_tag[j]) > 0xFFFFFFFF:
                raise MappingError(f"{item}: tag id out of range")
            if not np.all(np.isfinite(self.obs_pos_m[j])):
                raise MappingError(f"{item}: position is not finite")
            check_covariance(self.obs_cov_m2[j], 3, item)

    # -- binary form --
    def to_bytes(self) -> bytes:
        """Compact versioned binary form (see droneswarm.mapping.codec)."""
        from droneswarm.mapping.codec import encode

        return encode(self)

    @classmethod
    def from_bytes(cls, data: bytes) -> Submap:
        """Decode and validate; raises MappingError naming what is wrong."""
        from droneswarm.mapping.codec import decode

        return decode(data)

    @property
    def nbytes(self) -> int:
        """Size of the binary form in bytes (== len(self.to_bytes()))."""
        from droneswarm.mapping.codec import encoded_size

        return encoded_size(self)
