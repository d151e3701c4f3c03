"""A chaser's own frame: where it is in the world, and how well the swarm knows that.

A drone flies a DO_REPOSITION target in its own navigation frame. For a GPS drone that
frame is the world's (to its GPS noise, a few centimetres once averaged); a GPS-denied
drone's frame is the map merge's estimate (`WorldBuild.frames[s]`, its `world_from_local`
and `frame_cov_m2`), so its own world position carries that estimate's error, and so does
every point it is sent to: a chaser whose frame is 4 m off that "arrives" over a target
tracked by the others is 4 m off in truth, whatever the mission's estimate says.

The rule, from the numbers (`FrameRule`, arrival within radius_m = 3 m of the truth):

- sigma_m: the largest horizontal 1-sigma of the frame's covariance at its latest
  keyframe (frame_sigma_m).
- precise: k_sigma * sigma_m <= frame_share * radius_m (3 x sigma within a quarter of
  3 m: sigma <= 0.25 m). The rest of the radius is left to the target's track error and
  the chase's lag. GPS frames (0.03 m) are; the merged frames of the default scenario
  (0.3-0.6 m) are not.
- able: k_sigma * sigma_m < radius_m; a chaser that is not able can never honestly say it
  arrived (the frame alone could put it more than radius_m off), so it is not sent.
- arrival: the estimated distance plus k_sigma * sigma_m within radius_m (arrival_ok).

rank_chasers keeps the precise ones of the allowed chasers (in the order given); when
none is, the able ones, smallest sigma first; and says which were left out and why.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from droneswarm.missions.errors import PlanningError
from droneswarm.world.build import WorldBuild


@dataclass(frozen=True)
class FrameRule:
    radius_m: float = 3.0  # arrival must be within this of the truth (horizontal)
    k_sigma: float = 3.0  # how many sigmas of the frame's error are counted
    frame_share: float = 0.25  # of radius_m a precise chaser's k_sigma * sigma may take

    def __post_init__(self) -> None:
        if not (self.radius_m > 0 and self.k_sigma >= 0 and 0 < self.frame_share <= 1):
            raise PlanningError(f"FrameRule: invalid {self} (radius_m > 0, k_sigma >= 0, "
                                f"0 < frame_share <= 1)")

    def precise(self, sigma_m: float) -> bool:
        return self.k_sigma * sigma_m <= self.frame_share * self.radius_m

    def able(self, sigma_m: float) -> bool:
        return self.k_sigma * sigma_m < self.radius_m

    def arrival_ok(self, distance_m: float, sigma_m: float) -> bool:
        """The estimated distance and the frame's k_sigma error together within radius_m."""
        return distance_m + self.k_sigma * sigma_m <= self.radius_m


def frame_sigma_m(cov_m2: np.ndarray) -> float:
    """The largest horizontal 1-sigma (m) of a frame covariance (3, 3) m^2 (NED)."""
    c = np.asarray(cov_m2, dtype=float)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise PlanningError(f"frame covariance must be a finite (3, 3), got {c.shape}")
    h = 0.5 * (c[:2, :2] + c[:2, :2].T)
    return float(np.sqrt(max(float(np.linalg.eigvalsh(h)[-1]), 0.0)))


@dataclass(frozen=True)
class OwnFrame:
    """world_from_local (4, 4): the drone's local NED -> world NED, as the swarm estimates
    it; sigma_m: that estimate's horizontal 1-sigma (frame_sigma_m)."""

    world_from_local: np.ndarray
    sigma_m: float

    def __post_init__(self) -> None:
        t = np.array(self.world_from_local, dtype=float)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)) or not np.isfinite(self.sigma_m) \
                or self.sigma_m < 0:
            raise PlanningError(f"OwnFrame needs a finite (4, 4) transform and a sigma >= 0, "
                                f"got {t.shape}, sigma {self.sigma_m}")
        t.setflags(write=False)
        object.__setattr__(self, "world_from_local", t)

    def world_m(self, local_m: np.ndarray) -> np.ndarray:
        """(3,) local NED -> (3,) world NED."""
        r, p = self.world_from_local[:3, :3], self.world_from_local[:3, 3]
        return np.asarray(r @ np.asarray(local_m, dtype=float) + p)

    def local_m(self, world_m: np.ndarray) -> np.ndarray:
        """(3,) world NED -> (3,) the drone's local NED (where to send it to reach world_m)."""
        r, p = self.world_from_local[:3, :3], self.world_from_local[:3, 3]
        return np.asarray(r.T @ (np.asarray(world_m, dtype=float) - p))


def own_frame(build: WorldBuild, sysid: int) -> OwnFrame | None:
    """Drone sysid's world_from_local at its latest report (the transform its position and
    every reposition use) and that frame's sigma there; None without a known frame."""
    d, fr = build.world.drones.get(sysid), build.frames.get(sysid)
    if d is None or fr is None or not d.frame_known:
        return None
    t = build.world_from_local.get(sysid, fr.at(d.time_us))
    return OwnFrame(np.asarray(t), frame_sigma_m(fr.cov_at(d.time_us)))


def own_frames(build: WorldBuild) -> dict[int, OwnFrame]:
    """own_frame of each drone of build.world that has one."""
    return {s: f for s in sorted(build.world.drones) if (f := own_frame(build, s)) is not None}


@dataclass(frozen=True)
class ChaserRanking:
    """The chasers to use (best first), whether they are precise, and why others are not."""

    chasers: tuple[int, ...]
    precise: bool  # False: none was, chasers are the able ones by sigma
    sigma_m: Mapping[int, float]
    left_out: Mapping[int, str]  # sysid -> why it is not among chasers


def rank_chasers(allowed: Sequence[int], sigma_m: Mapping[int, float],
                 rule: FrameRule | None = None) -> ChaserRanking:
    """See the module docstring. allowed: sysids in their trust order; sigma_m: each one's
    frame sigma (a sysid without one is left out: its frame is not known)."""
    r = rule or FrameRule()
    known = [s for s in allowed if s in sigma_m]
    why = {s: "no frame estimate" for s in allowed if s not in sigma_m}
    precise = [s for s in known if r.precise(sigma_m[s])]
    if precise:
        for s in known:
            if s not in precise:
                why[s] = (f"frame sigma {sigma_m[s]:.2f} m: {r.k_sigma:g} sigma > "
                          f"{r.frame_share:g} x {r.radius_m:g} m, a precise chaser is free")
        return ChaserRanking(tuple(precise), True, dict(sigma_m), why)
    able = sorted((s for s in known if r.able(sigma_m[s])), key=lambda s: (sigma_m[s], s))
    for s in known:
        if s not in able:
            why[s] = (f"frame sigma {sigma_m[s]:.2f} m: {r.k_sigma:g} sigma >= "
                      f"{r.radius_m:g} m, it could never be sure to arrive")
    return ChaserRanking(tuple(able), False, dict(sigma_m), why)
