"""droneswarm.fusion: exactly-once, order-independent fusion of many drones' estimates.

A pure library (numpy, scipy): information-form fusion, an exactly-once ledger keyed by
(source, seq), chi-squared gating that is a function of the set (not of arrival order),
per-source trust with quarantine, conflict reports, covariance intersection and a
constant-velocity target tracker. Five lines:

    from droneswarm.fusion import Contribution, Ledger
    ledger = Ledger()
    ledger.add(Contribution.from_mean_std(1, 0, 0, ("tag", 7), [4.0, -2.0, 1.0], 0.5))
    ledger.add(Contribution.from_mean_std(2, 0, 0, ("tag", 7), [4.2, -2.1, 0.9], 0.7))
    print(ledger.belief(("tag", 7)), ledger.trust())

Contributions are (source, seq, time_us, key, estimate); the belief of a key is a pure
function of the set received, identical on every replica. See ledger.py for the order of
work, robust.py for the gate, trust.py for quarantine, FusionConfig for every tunable.
"""

from droneswarm.fusion.ci import CIResult, covariance_intersection
from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.contribution import Contribution, ContributionId, Source
from droneswarm.fusion.errors import FusionError, InvalidContributionError
from droneswarm.fusion.gating import chi2_bound
from droneswarm.fusion.information import (
    drones_needed_for_std,
    from_information,
    fuse_information,
    fused_std,
    to_information,
)
from droneswarm.fusion.ledger import Ledger, NoEstimateError
from droneswarm.fusion.results import (
    AddManyResult,
    AddResult,
    Belief,
    Cluster,
    ConflictReport,
    LedgerStats,
    TrustReport,
)
from droneswarm.fusion.summary import LedgerSummary, SourceSummary
from droneswarm.fusion.tracker import TargetTracker, TrackEstimate
from droneswarm.fusion.trust import SourceTests

__all__ = [
    "AddManyResult",
    "AddResult",
    "Belief",
    "CIResult",
    "Cluster",
    "ConflictReport",
    "Contribution",
    "ContributionId",
    "FusionConfig",
    "FusionError",
    "InvalidContributionError",
    "Ledger",
    "LedgerStats",
    "LedgerSummary",
    "NoEstimateError",
    "Source",
    "SourceSummary",
    "SourceTests",
    "TargetTracker",
    "TrackEstimate",
    "TrustReport",
    "chi2_bound",
    "covariance_intersection",
    "drones_needed_for_std",
    "from_information",
    "fuse_information",
    "fused_std",
    "to_information",
]
