"""droneswarm.fusion: exactly-once, order-independent fusion of many drones' estimates.

A pure library (numpy, scipy): information-form fusion, an exactly-once ledger keyed by
(source, seq), chi-squared gating that is a function of the set (not of arrival order),
per-source trust with quarantine, conflict reports, covariance intersection and a
constant-velocity target tracker. Five lines:

    from droneswarm.fusion import Contribution, Ledger
    ledger = Ledger()
    ledger.add(Contribution.from_mean_cov(source=1, seq=0, time_us=0, key=("tag", 7),
                                          mean=[4.0, -2.0, 1.0], cov=np.diag([0.5, 0.8, 0.3])))
    print(ledger.belief(("tag", 7)).mean, ledger.trust())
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
