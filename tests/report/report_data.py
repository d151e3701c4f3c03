"""Hand-made summaries and world models for the report tests (no flight needed)."""

from __future__ import annotations

import numpy as np

from droneswarm.geo import GeoOrigin
from droneswarm.report.summary import (
    DroneRow,
    FlightSummary,
    LandmarkRow,
    SoloRow,
    SoloTag,
)
from droneswarm.world.model import DroneEstimate, LandmarkEstimate, TargetEstimate, WorldModel

ORIGIN = GeoOrigin(47.0, 8.0, 400.0)

# the real ledger's evidence sentence, made longer still: it must never wrap a table cell
LONG_EVIDENCE = (
    "quarantined: 5 of the first 5 gated contributions after seq -1 were rejected by the "
    "chi-squared gate (>= 30% with >= 5 rejections), crossing at seq 4; overall 126 of 147 "
    "rejected; " + "a very long explanation " * 12
)


def summary(*, fused_wins: bool = True, has_truth: bool = True,
            evidence: str = LONG_EVIDENCE) -> FlightSummary:
    """4 drones, drone 2 quarantined, drones 3 and 4 GPS-denied (merged frames).

    fused_wins=False makes drone 4's fused RMS worse than its own on tag 7, which only the
    GPS-denied drones 3 and 4 saw, and on tag 2, which GPS drone 1 also saw (and estimated
    worse than drone 4)."""
    t = has_truth
    lms = (
        LandmarkRow(0, 0.071 if t else None, 0.039, 99, 0, 0.074 if t else None, 1, (1,)),
        LandmarkRow(2, 0.45 if t else None, 1.12, 161, 3, 0.30 if t else None, 4, (1, 4),
                    "covariance-intersection"),
        LandmarkRow(7, 0.212 if t else None, 0.186, 131, 40, 0.107 if t else None, 4, (3, 4)),
        LandmarkRow(11, float("nan") if t else None, 1.57, 62, 0, None, None, (3,)),
    )
    drones = (
        DroneRow(1, 0.03 if t else None, 0.24 if t else None, 352, 0, False, "", True, "gps"),
        DroneRow(2, 0.04 if t else None, float("nan") if t else None, 21, 126, True, evidence,
                 True, "gps"),
        DroneRow(3, 0.30 if t else None, 0.35 if t else None, 406, 0, False, "", True,
                 "merged", link_ok=False),
        DroneRow(4, None, None, 562, 0, False, "", False, "unaligned"),
    )
    d4_fused = 0.30 if not fused_wins else 0.15
    solo = () if not t else (
        SoloRow(1, 2, 0.094, 0.092, (SoloTag(0, 0.074, 0.071), SoloTag(2, 0.5, 0.45))),
        SoloRow(3, 2, 0.316, 0.271, (SoloTag(7, 0.4, 0.212), SoloTag(11, 0.2, 0.2))),
        SoloRow(4, 2, 0.265, d4_fused, (
            SoloTag(2, 0.30, 0.45 if not fused_wins else 0.2),
            SoloTag(7, 0.107, 0.212 if not fused_wins else 0.1))),
    )
    return FlightSummary(lms, drones, {1: 0.07} if t else {}, 234_990, 1_033_761, solo, t,
                         ("map merge: 1 closure refused",))


def world(*, faulty: int | None = 2, n_drones: int = 4) -> WorldModel:
    rng = np.random.default_rng(7)
    landmarks = {}
    for tag in range(6):
        a = rng.normal(size=(3, 3)) * 0.3
        landmarks[tag] = LandmarkEstimate(tag, np.array([10.0 * tag, 5.0 + 8 * tag, 0.0]),
                                          a @ a.T + 0.01 * np.eye(3), 50, tag, "information-sum")
    drones = {
        s: DroneEstimate(s, 1_000_000, np.array([0.0, 10.0 * s, -20.0]), 0.0, np.eye(4),
                         s != 4, 80.0, "AUTO", True, s != 3, faulty=s == faulty,
                         fault_evidence=LONG_EVIDENCE if s == faulty else "")
        for s in range(1, n_drones + 1)
    }
    targets = {1: TargetEstimate(1, 1_000_000, np.array([30.0, 40.0, 0.0]), np.zeros(3),
                                 np.eye(6), 12)}
    return WorldModel(9, 1_000_000, ORIGIN, landmarks, targets, drones, 147)


def tracks(n_drones: int = 4) -> dict[int, np.ndarray]:
    """sysid -> (N, 3) lawnmower-ish world NED track."""
    out = {}
    for s in range(1, n_drones + 1):
        n = np.concatenate([np.linspace(0, 60, 30), np.linspace(60, 0, 30)])
        e = np.concatenate([np.full(30, 12.0 * s), np.full(30, 12.0 * s + 6)])
        out[s] = np.column_stack([n, e, np.full(60, -20.0)])
    return out
