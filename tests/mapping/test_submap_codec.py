"""Submap binary form: round trip, validation on load, size against the raw stream."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from droneswarm.mapping import MappingError, Submap
from droneswarm.mapping.codec import _HEADER


def _resign(b: bytes) -> bytes:
    """Recompute the CRC so a test reaches the semantic checks behind it."""
    return b[:-4] + struct.pack("<I", zlib.crc32(b[:-4]))


def test_round_trip_full_and_delta(world) -> None:
    lm = world.maps[2]
    full = lm.submap()
    back = Submap.from_bytes(full.to_bytes())
    assert back.nbytes == full.nbytes == len(full.to_bytes())
    assert back.drone_id == 2 and back.version == full.version and back.base_version == 0
    assert np.array_equal(back.kf_times_us, full.kf_times_us)
    assert np.allclose(back.kf_poses, full.kf_poses, atol=1e-12)
    assert np.allclose(back.edge_rel, full.edge_rel, atol=1e-12)
    assert np.allclose(back.edge_cov, full.edge_cov, rtol=1e-6)
    assert np.array_equal(back.obs_tag, full.obs_tag)
    assert np.allclose(back.obs_pos_m, full.obs_pos_m, atol=1e-5)
    delta = lm.delta_since(full.version // 2)
    d2 = Submap.from_bytes(delta.to_bytes())
    assert d2.base_version == full.version // 2 and d2.kf_start == delta.kf_start


def test_size_against_the_raw_telemetry(world) -> None:
    """The default synthetic scenario: a submap is well under half the raw stream."""
    for lm in world.maps.values():
        s = lm.submap()
        ratio = s.raw_nbytes / s.nbytes
        assert 2.0 < ratio < 3.5, ratio  # pinned: measured about 2.3-2.4 here


@pytest.mark.parametrize("mutate, message", [
    (lambda b: b"XXXX" + b[4:], "bad magic"),
    (lambda b: b[:-10], "length"),
    (lambda b: b[:60] + bytes([b[60] ^ 0xFF]) + b[61:], "CRC"),
    (lambda b: b[:4] + bytes([9]) + b[5:], "format 9"),
])
def test_corrupt_bytes_are_rejected(world, mutate, message) -> None:
    b = world.maps[1].submap().to_bytes()
    with pytest.raises(MappingError, match=message):
        Submap.from_bytes(mutate(b))


def test_nan_pose_and_non_pd_covariance_are_named(world) -> None:
    s = world.maps[1].submap()
    b = bytearray(s.to_bytes())
    kf_item = 8 + 7 * 8
    off = _HEADER.size + 3 * kf_item + 8  # keyframe 3, x
    b[off:off + 8] = struct.pack("<d", float("nan"))
    with pytest.raises(MappingError, match="keyframe 3: pose is not finite"):
        Submap.from_bytes(_resign(bytes(b)))
    poses = s.kf_poses.copy()
    poses[5, 0, 3] = np.nan
    with pytest.raises(MappingError, match="drone 1 submap .* keyframe 5"):
        Submap(drone_id=1, version=1, kf_times_us=s.kf_times_us, kf_poses=poses)
    cov = s.edge_cov.copy()
    cov[2] = -cov[2]
    with pytest.raises(MappingError, match="edge 2: covariance is not positive definite"):
        Submap(drone_id=1, version=s.version, kf_times_us=s.kf_times_us, kf_poses=s.kf_poses,
               edge_kind=s.edge_kind, edge_from=s.edge_from, edge_to_drone=s.edge_to_drone,
               edge_to=s.edge_to, edge_rel=s.edge_rel, edge_cov=cov)


def test_edge_to_a_missing_keyframe_is_named(world) -> None:
    s = world.maps[1].submap()
    to = s.edge_to.copy()
    to[0] = 10_000
    with pytest.raises(MappingError, match="edge 0: odometry must join|edge 0: to keyframe"):
        Submap(drone_id=1, version=s.version, kf_times_us=s.kf_times_us, kf_poses=s.kf_poses,
               edge_kind=s.edge_kind, edge_from=s.edge_from, edge_to_drone=s.edge_to_drone,
               edge_to=to, edge_rel=s.edge_rel, edge_cov=s.edge_cov)
    kf = s.obs_kf.copy()
    kf[1] = s.n_keyframes
    with pytest.raises(MappingError, match="observation 1 .*keyframe .* does not exist"):
        Submap(drone_id=1, version=s.version, kf_times_us=s.kf_times_us, kf_poses=s.kf_poses,
               obs_kf=kf, obs_tag=s.obs_tag, obs_pos_m=s.obs_pos_m, obs_cov_m2=s.obs_cov_m2)
