"""DroneStore: the merger's exactly-once copy of each drone's submap, applied by version.

A full submap (base_version 0) replaces what is held when it is newer; a delta applies only
on top of exactly its base_version; an older or equal version is a duplicate and is
ignored. Anything else is a broken sequence: MappingError, and the held copy is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from droneswarm.mapping.errors import MappingError
from droneswarm.mapping.submap import EdgeKind, Submap, dof_of


@dataclass
class DroneData:
    """Everything received from one drone, concatenated in item order."""

    drone_id: int
    dim: int
    version: int
    kf_times_us: np.ndarray
    kf_poses: np.ndarray  # (n, 4, 4) local frame
    e_kind: np.ndarray
    e_from: np.ndarray
    e_to_drone: np.ndarray
    e_to: np.ndarray
    e_rel: np.ndarray
    e_cov: np.ndarray
    o_kf: np.ndarray
    o_tag: np.ndarray
    o_pos: np.ndarray
    o_cov: np.ndarray
    raw_nbytes: int
    received_nbytes: int

    @property
    def n_kf(self) -> int:
        return len(self.kf_times_us)

    def intra_mask(self) -> np.ndarray:
        return self.e_to_drone == self.drone_id

    def has_intra_closures(self) -> bool:
        return bool(np.any((self.e_kind == EdgeKind.CLOSURE) & self.intra_mask()))


def _empty(drone_id: int, dim: int) -> DroneData:
    dof = dof_of(dim)
    z = np.zeros(0, np.int64)
    return DroneData(drone_id, dim, 0, z, np.zeros((0, 4, 4)), z, z, z, z,
                     np.zeros((0, 4, 4)), np.zeros((0, dof, dof)), z, z, np.zeros((0, 3)),
                     np.zeros((0, 3, 3)), 0, 0)


def _cat(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.concatenate([a, b]) if len(a) else np.array(b)


class DroneStore:
    """All drones' data; `apply` returns False for a duplicate, raises on a broken sequence."""

    def __init__(self) -> None:
        self.drones: dict[int, DroneData] = {}

    def apply(self, s: Submap) -> bool:
        held = self.drones.get(s.drone_id)
        if held is not None and s.dim != held.dim:
            raise MappingError(f"{s.name}: dim {s.dim} but drone {s.drone_id} was {held.dim}D")
        held_version = 0 if held is None else held.version
        if s.version <= held_version:
            return False  # duplicate or older: already counted
        if s.base_version == 0:
            base = _empty(s.drone_id, s.dim)
        elif s.base_version == held_version and held is not None:
            base = held
            if s.kf_start != held.n_kf:
                raise MappingError(f"{s.name}: starts at keyframe {s.kf_start} but drone "
                                   f"{s.drone_id} holds {held.n_kf} keyframes")
        else:
            raise MappingError(
                f"{s.name}: broken version sequence, the merger holds v{held_version} of "
                f"drone {s.drone_id}; send the deltas from v{held_version} or a full submap")
        self.drones[s.drone_id] = DroneData(
            drone_id=s.drone_id, dim=s.dim, version=s.version,
            kf_times_us=_cat(base.kf_times_us, s.kf_times_us),
            kf_poses=_cat(base.kf_poses, s.kf_poses),
            e_kind=_cat(base.e_kind, s.edge_kind), e_from=_cat(base.e_from, s.edge_from),
            e_to_drone=_cat(base.e_to_drone, s.edge_to_drone), e_to=_cat(base.e_to, s.edge_to),
            e_rel=_cat(base.e_rel, s.edge_rel), e_cov=_cat(base.e_cov, s.edge_cov),
            o_kf=_cat(base.o_kf, s.obs_kf), o_tag=_cat(base.o_tag, s.obs_tag),
            o_pos=_cat(base.o_pos, s.obs_pos_m), o_cov=_cat(base.o_cov, s.obs_cov_m2),
            raw_nbytes=base.raw_nbytes + s.raw_nbytes,
            received_nbytes=base.received_nbytes + s.nbytes,
        )
        return True
