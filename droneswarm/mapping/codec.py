"""Binary form of a Submap: little-endian, versioned, CRC-checked, validated on load.

Layout (format 1): a 48-byte header, then the keyframe, edge and observation records as
packed numpy structured arrays, then a CRC-32 of everything before it.

    header  magic b"DSSM", format u8, dim u8, drone_id u16, version u32, base_version u32,
            kf_start u32, n_kf u32, n_edge u32, n_obs u32, raw_nbytes u64, reserved 8 bytes
    kf      time_us i64, pose (Pose3: x y z qw qx qy qz | Pose2: x y theta) f64
    edge    kind u8, to_drone u16, from u32, to u32, rel pose f64 (as kf), cov upper f32
    obs     kf u32, tag u32, pos_m 3 x f32, cov_m2 upper 6 x f32

Poses keep float64 (metre-scale maps hundreds of metres wide); covariances and
body-frame tag offsets keep float32 (relative error 1e-7, far below their own spread).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.geometry import planar_pose
from droneswarm.mapping.submap import Submap, dof_of
from droneswarm.rotations import matrix_to_quat_wxyz, matrix_yaw_rad, quat_wxyz_to_matrix

MAGIC = b"DSSM"
FORMAT = 1
_HEADER = struct.Struct("<4sBBHIIIIIIQ8x")


def _dtypes(dim: int) -> tuple[np.dtype, np.dtype, np.dtype]:
    npose = 3 if dim == 2 else 7
    ncov = dof_of(dim) * (dof_of(dim) + 1) // 2
    kf = np.dtype([("t", "<i8"), ("pose", "<f8", (npose,))])
    edge = np.dtype([("kind", "u1"), ("to_drone", "<u2"), ("frm", "<u4"), ("to", "<u4"),
                     ("rel", "<f8", (npose,)), ("cov", "<f4", (ncov,))])
    obs = np.dtype([("kf", "<u4"), ("tag", "<u4"), ("pos", "<f4", (3,)), ("cov", "<f4", (6,))])
    return kf, edge, obs


def _pack_poses(t: np.ndarray, dim: int) -> np.ndarray:
    if dim == 2:
        return np.array([[p[0, 3], p[1, 3], matrix_yaw_rad(p)] for p in t]).reshape(-1, 3)
    return np.array([[*p[:3, 3], *matrix_to_quat_wxyz(p[:3, :3])] for p in t]).reshape(-1, 7)


def _unpack_poses(v: np.ndarray, dim: int) -> np.ndarray:
    out = np.zeros((len(v), 4, 4))
    for i, row in enumerate(v.astype(float)):
        if dim == 2:
            out[i] = planar_pose(row[0], row[1], row[2])
        else:
            out[i] = np.eye(4)
            if not np.all(np.isfinite(row)) or np.linalg.norm(row[3:]) == 0:
                out[i][:] = np.nan
                continue
            out[i][:3, :3] = quat_wxyz_to_matrix(row[3:])
            out[i][:3, 3] = row[:3]
    return out


def _upper(c: np.ndarray) -> np.ndarray:
    n = c.shape[-1]
    iu = np.triu_indices(n)
    return c[:, iu[0], iu[1]].reshape(len(c), len(iu[0]))


def _full(u: np.ndarray, n: int) -> np.ndarray:
    iu = np.triu_indices(n)
    c = np.zeros((len(u), n, n))
    c[:, iu[0], iu[1]] = u
    c[:, iu[1], iu[0]] = u
    return c


def encoded_size(s: Submap) -> int:
    """len(encode(s)) without encoding."""
    kf_dt, edge_dt, obs_dt = _dtypes(s.dim)
    return (_HEADER.size + s.n_keyframes * kf_dt.itemsize + len(s.edge_kind) * edge_dt.itemsize
            + len(s.obs_kf) * obs_dt.itemsize + 4)


def encode(s: Submap) -> bytes:
    """Submap -> bytes."""
    kf_dt, edge_dt, obs_dt = _dtypes(s.dim)
    kf = np.zeros(s.n_keyframes, kf_dt)
    kf["t"] = s.kf_times_us
    kf["pose"] = _pack_poses(s.kf_poses, s.dim)
    edge = np.zeros(len(s.edge_kind), edge_dt)
    edge["kind"], edge["to_drone"] = s.edge_kind, s.edge_to_drone
    edge["frm"], edge["to"] = s.edge_from, s.edge_to
    edge["rel"] = _pack_poses(s.edge_rel, s.dim)
    edge["cov"] = _upper(s.edge_cov)
    obs = np.zeros(len(s.obs_kf), obs_dt)
    obs["kf"], obs["tag"], obs["pos"] = s.obs_kf, s.obs_tag, s.obs_pos_m
    obs["cov"] = _upper(s.obs_cov_m2)
    header = _HEADER.pack(MAGIC, FORMAT, s.dim, s.drone_id, s.version, s.base_version,
                          s.kf_start, len(kf), len(edge), len(obs), s.raw_nbytes)
    body = header + kf.tobytes() + edge.tobytes() + obs.tobytes()
    return body + struct.pack("<I", zlib.crc32(body))


def decode(data: bytes) -> Submap:
    """bytes -> validated Submap; MappingError names what is wrong."""
    b = bytes(data)
    if len(b) < _HEADER.size + 4:
        raise MappingError(f"submap bytes: {len(b)} bytes is shorter than a header")
    magic, fmt, dim, drone, version, base, kf_start, n_kf, n_edge, n_obs, raw = (
        _HEADER.unpack_from(b))
    if magic != MAGIC:
        raise MappingError(f"submap bytes: bad magic {magic!r}, expected {MAGIC!r}")
    if fmt != FORMAT:
        raise MappingError(f"submap bytes: format {fmt} is not supported (this reads {FORMAT})")
    if dim not in (2, 3):
        raise MappingError(f"submap bytes: dim {dim} must be 2 or 3")
    kf_dt, edge_dt, obs_dt = _dtypes(dim)
    expect = (_HEADER.size + n_kf * kf_dt.itemsize + n_edge * edge_dt.itemsize
              + n_obs * obs_dt.itemsize + 4)
    if len(b) != expect:
        raise MappingError(f"submap bytes (drone {drone} v{version}): length {len(b)} "
                           f"but the header announces {expect}")
    (crc,) = struct.unpack_from("<I", b, len(b) - 4)
    if crc != zlib.crc32(b[:-4]):
        raise MappingError(f"submap bytes (drone {drone} v{version}): CRC mismatch (corrupt)")
    off = _HEADER.size
    kf = np.frombuffer(b, kf_dt, n_kf, off)
    off += kf.nbytes
    edge = np.frombuffer(b, edge_dt, n_edge, off)
    off += edge.nbytes
    obs = np.frombuffer(b, obs_dt, n_obs, off)
    dof = dof_of(dim)
    return Submap(
        drone_id=drone, version=version, base_version=base, dim=dim, kf_start=kf_start,
        kf_times_us=kf["t"].astype(np.int64), kf_poses=_unpack_poses(kf["pose"], dim),
        edge_kind=edge["kind"].astype(np.int64), edge_from=edge["frm"].astype(np.int64),
        edge_to_drone=edge["to_drone"].astype(np.int64), edge_to=edge["to"].astype(np.int64),
        edge_rel=_unpack_poses(edge["rel"], dim), edge_cov=_full(edge["cov"], dof),
        obs_kf=obs["kf"].astype(np.int64), obs_tag=obs["tag"].astype(np.int64),
        obs_pos_m=obs["pos"].astype(float), obs_cov_m2=_full(obs["cov"], 3), raw_nbytes=raw,
    )
