"""WorldModel: the immutable snapshot the supervisor publishes and planners read.

Frames: the world frame is NED in metres at the swarm's GeoOrigin (droneswarm.geo).
Each drone's odometry lives in its own local NED frame (origin where it started,
yaw unknown when GPS-denied); `DroneEstimate.world_from_local` maps it into the world.
Covariances are in m^2 (positions) and m^2/s^2 (velocities).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from droneswarm.geo import GeoOrigin


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class LandmarkEstimate:
    """A fused AprilTag landmark. position_m: (3,) world NED; cov_m2: (3, 3)."""

    tag_id: int
    position_m: np.ndarray
    cov_m2: np.ndarray
    n_accepted: int
    n_rejected: int
    rule: str  # which fusion rule produced it: "information-sum" or "covariance-intersection"
    conflict: bool = False  # two consistent clusters disagree: see fusion's report
    conflict_sources: tuple[int, ...] = ()  # the drones of the cluster not shown, if any
    n_equivocated: int = 0  # ids sent with two contents: every version excluded
    quarantined_sources: tuple[int, ...] = ()  # drones whose observations were excluded

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_m", _frozen(self.position_m))
        object.__setattr__(self, "cov_m2", _frozen(self.cov_m2))

    @property
    def sigma_m(self) -> float:
        """Root of the mean positional variance, sqrt(trace(cov) / 3)."""
        return float(np.sqrt(np.trace(self.cov_m2) / 3.0))


@dataclass(frozen=True)
class TargetEstimate:
    """A tracked moving target at time_us. position_m, velocity_mps: (3,); cov: (6, 6)."""

    target_id: int
    time_us: int
    position_m: np.ndarray
    velocity_mps: np.ndarray
    cov: np.ndarray
    n_accepted: int
    n_rejected: int = 0  # gated out (before the track started, or against its prediction)
    n_equivocated: int = 0
    # the tracker's work, not its belief (which is a function of the set): sightings that
    # came older than its processed tail, and the whole-set re-filters they (or removals)
    # cost; they depend on how the sightings arrived (fusion.TargetTracker)
    late_observations: int = 0
    refilters: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_m", _frozen(self.position_m))
        object.__setattr__(self, "velocity_mps", _frozen(self.velocity_mps))
        object.__setattr__(self, "cov", _frozen(self.cov))

    def predict_m(self, time_us: int) -> np.ndarray:
        """Constant-velocity prediction of the position (3,) at time_us."""
        dt_s = (time_us - self.time_us) * 1e-6
        return np.asarray(self.position_m + dt_s * self.velocity_mps)


@dataclass(frozen=True)
class DroneEstimate:
    """One drone as the swarm believes it. position_m: (3,) world NED."""

    sysid: int
    time_us: int
    position_m: np.ndarray
    yaw_rad: float
    world_from_local: np.ndarray  # (4, 4) homogeneous transform, local NED -> world NED
    frame_known: bool  # False until GPS or shared landmarks align its frame
    battery_pct: float
    mode: str
    armed: bool
    link_ok: bool
    faulty: bool = False
    fault_evidence: str = ""
    # frames claiming this drone refused by link security (signing, pinning) and CRC or
    # truncation, by reason, as (reason, count) pairs sorted by reason; see
    # droneswarm.mavlink.security
    security: tuple[tuple[str, int], ...] = ()
    # Fusion's trust numbers (droneswarm.fusion.TrustReport): log10 p-values of the
    # rejection, consistency, minority and equivocation tests; its equivocated ids; the
    # landmarks where it was the minority of a conflict.
    trust_log10_p: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    equivocated: int = 0
    minority_keys: int = 0
    trust_evidence: str = ""
    # degrees of freedom its consistency test ran on (3 per tag it shares with the others)
    consistency_dof: int = 0
    # why the map merge could not align this drone's frame (or found it ambiguous), from
    # droneswarm.mapping.MergeResult.frame_reasons; "" for GPS frames and clean merges
    frame_reason: str = ""

    @property
    def security_refused(self) -> int:
        """Frames refused by signing or pinning (not CRC errors or truncation)."""
        return sum(n for r, n in self.security if r not in ("crc", "truncated", "repinned"))

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_m", _frozen(self.position_m))
        object.__setattr__(self, "world_from_local", _frozen(self.world_from_local))


@dataclass(frozen=True)
class WorldModel:
    """One version of the swarm's shared belief. Immutable; a new version replaces it."""

    version: int
    time_us: int
    origin: GeoOrigin
    landmarks: Mapping[int, LandmarkEstimate] = field(default_factory=dict)
    targets: Mapping[int, TargetEstimate] = field(default_factory=dict)
    drones: Mapping[int, DroneEstimate] = field(default_factory=dict)
    rejected_observations: int = 0
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("landmarks", "targets", "drones"):
            object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))

    def __reduce__(self) -> tuple[type, tuple[object, ...]]:
        # read-only mapping views do not pickle; rebuild them (world models cross processes)
        return (type(self), (self.version, self.time_us, self.origin, dict(self.landmarks),
                             dict(self.targets), dict(self.drones), self.rejected_observations,
                             self.notes))

    @property
    def faulty_drones(self) -> list[int]:
        return sorted(s for s, d in self.drones.items() if d.faulty)
