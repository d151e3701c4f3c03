"""Which drones may chase a target: those whose trust the fusion has established.

"Not quarantined yet" is not enough: a drone with a confidently wrong camera is often the
first to see a target (and the nearest), and is quarantined only once it has shared enough
tags with the others for its bias to show. Its own sightings feed the target's track, so a
chase planned on them is metres off, and it is dropped mid-chase. The rule, per drone:

- established: not quarantined; at least min_shared_tags of its tags also seen by the
  other sources, so its consistency test has run on them (a liar that shares few tags
  has not been tested yet); at least min_accepted of its contributions accepted by the
  fusion's gate against the other sources (its tags agree with others'); at most
  max_rejected_frac of its gated contributions rejected; every trust test's p-value
  (rejections, consistency, minority, equivocation) at least 10**min_log10_p, i.e. no
  disagreement that is significant even well before the quarantine threshold; never the
  minority of a conflict; no equivocated ids.
- otherwise: the reason, named (the first rule it breaks).

choose_chasers() keeps the established ones of the candidates; when none is, it falls
back to the candidates that are not quarantined and share the most tags with the others
(the best tested), ranked by their standing (the largest smallest p-value first).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from droneswarm.missions.errors import PlanningError
from droneswarm.world import DroneEstimate


@dataclass(frozen=True)
class ChaserTrustConfig:
    min_shared_tags: int = 5  # tags its consistency test ran on (FusionConfig.trust_min_keys)
    min_accepted: int = 10  # contributions accepted against the other sources
    max_rejected_frac: float = 0.1  # of its gated (accepted + rejected) contributions
    min_log10_p: float = -2.0  # every trust test's p-value at least 1e-2

    def __post_init__(self) -> None:
        if (self.min_accepted < 0 or self.min_shared_tags < 0 or self.min_log10_p > 0.0
                or not 0.0 <= self.max_rejected_frac <= 1.0):
            raise PlanningError(f"ChaserTrustConfig: invalid {self} (min_accepted, "
                                f"min_shared_tags >= 0, 0 <= max_rejected_frac <= 1, "
                                f"min_log10_p <= 0)")


@dataclass(frozen=True)
class ChaserStanding:
    """One drone's trust as a chaser: established, or the reason it is not."""

    sysid: int
    established: bool
    reason: str  # "" when established
    accepted: int
    rejected: int
    worst_log10_p: float  # the smallest of its four trust tests' log10 p-values
    shared_tags: int = 0  # tags its consistency test ran on


def standing(drone: DroneEstimate, accepted: int, rejected: int,
             config: ChaserTrustConfig | None = None) -> ChaserStanding:
    """The standing of drone, with its accepted / rejected counts (WorldBuild.accepted)."""
    cfg = config or ChaserTrustConfig()
    worst = min(drone.trust_log10_p)
    gated = accepted + rejected
    shared = drone.consistency_dof // 3
    if drone.faulty:
        why = "quarantined"
    elif shared < cfg.min_shared_tags:
        why = f"only {shared} tags shared with the others (< {cfg.min_shared_tags})"
    elif accepted < cfg.min_accepted:
        why = f"only {accepted} contributions accepted (< {cfg.min_accepted})"
    elif rejected > cfg.max_rejected_frac * gated:
        why = f"{rejected} of {gated} contributions rejected (> {cfg.max_rejected_frac:.0%})"
    elif worst < cfg.min_log10_p:
        why = f"a trust test at log10 p={worst:.1f} (< {cfg.min_log10_p:g})"
    elif drone.minority_keys:
        why = f"the minority of a conflict on {drone.minority_keys} keys"
    elif drone.equivocated:
        why = f"{drone.equivocated} ids equivocated"
    else:
        why = ""
    return ChaserStanding(drone.sysid, not why, why, accepted, rejected, worst, shared)


@dataclass(frozen=True)
class ChaserChoice:
    """The drones allowed to chase (sysids, best standing first) and every standing."""

    allowed: tuple[int, ...]
    established: bool  # False: none was, allowed is the not-quarantined fallback
    standings: Mapping[int, ChaserStanding]


def choose_chasers(drones: Mapping[int, DroneEstimate], candidates: Iterable[int],
                   accepted: Mapping[int, int], rejected: Mapping[int, int],
                   config: ChaserTrustConfig | None = None) -> ChaserChoice:
    """The candidates allowed to chase (see the module docstring); a candidate missing from
    drones is not allowed (nothing is known of it)."""
    st = {s: standing(drones[s], accepted.get(s, 0), rejected.get(s, 0), config)
          for s in sorted(set(candidates)) if s in drones}
    ok = tuple(s for s, x in st.items() if x.established)
    if ok:
        return ChaserChoice(ok, True, st)
    alive = [s for s in st if not drones[s].faulty]
    most = max((st[s].shared_tags for s in alive), default=0)
    rest = sorted((s for s in alive if st[s].shared_tags == most),
                  key=lambda s: (-st[s].worst_log10_p, -st[s].accepted, s))
    return ChaserChoice(tuple(rest), False, st)
