"""FusionConfig: every tunable of droneswarm.fusion in one flat, frozen dataclass.

Flat and made of plain types so the supervisor can override a field by name
(`--set fusion.gate_confidence=0.99`) and save the effective config next to a run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

from droneswarm.errors import ConfigError


@dataclass(frozen=True)
class FusionConfig:
    """Tunables of the ledger, the gate, trust, conflict reports and the tracker."""

    # Chi-squared gate: probability mass inside the bound for the state's dimension. A
    # row beyond the gate_confidence bound counts as a rejection in its source's trust
    # evidence (the false-alarm rate trust tests against); it is left out of the fusion
    # only beyond the (wider) fuse_confidence bound, so the gate's own false alarms do
    # not cost honest information while a persistent liar is quarantined on evidence.
    gate_confidence: float = 0.997
    fuse_confidence: float = 0.9999
    # The gate starts from the rows near a robust centre (median over sources of each
    # source's median) and then takes at most gate_max_steps batch steps: every row is
    # tested against the fusion of the OTHER sources' accepted rows, every source's block
    # on the key against the same fusion. The step count does not grow with the outliers.
    gate_max_steps: int = 8
    # A source's block on a key is left out when its distance exceeds the bound at this
    # (stricter) confidence: a few false alarms per flight cost honest information, and
    # the trust tests, which sum the same distances over keys, find the small biases.
    gate_block_confidence: float = 0.99999
    # Trust: a source is quarantined when one of its whole-history tests is significant at
    # trust_alpha (false alarms per source and test): rejected rows against a binomial with
    # trust_rejection_base_rate (the gate's 1 - gate_confidence plus model error), at least
    # trust_min_gated tested rows; the consistency of its blocks with the other sources
    # (sum of chi-squared distances over at least trust_min_keys keys); being the minority
    # cluster of a conflict (trust_minority_base_rate per key); equivocated ids
    # (trust_equivocation_base_rate per id). Sources are quarantined one at a time, the
    # most significant first, each decision re-tested without the sources already out.
    trust_alpha: float = 1e-4
    trust_rejection_base_rate: float = 0.05
    trust_min_gated: int = 5
    trust_min_keys: int = 5
    trust_minority_base_rate: float = 0.05
    trust_equivocation_base_rate: float = 0.01
    # The consistency test divides a source's summed distances by the pooled distance per
    # dof of the other sources (covariances are never exact, and over thousands of
    # degrees of freedom a 10% mis-modelling shared by the fleet would look significant),
    # and by at least this: 1.0 is the exact chi-squared test where the fleet's
    # covariances are right (a fixed 1.5 hid drifting and intermittent liars at 2
    # observations per landmark, see bench/liars.py).
    trust_consistency_scale: float = 1.0
    # Two clusters are a conflict (not one cluster plus outliers) when the second holds at
    # least conflict_min_fraction as many contributions as the first, and at least
    # conflict_min_sources distinct sources (or as many sources as the first).
    conflict_min_fraction: float = 0.25
    conflict_min_sources: int = 2
    # Input checks.
    max_future_us: int = 5_000_000  # time_us may lead the caller's now_us by this much
    symmetry_rtol: float = 1e-9  # |A - A^T| <= rtol * max|A|
    max_condition: float = 1e12  # eigenvalue ratio of a covariance / information matrix
    # Covariance intersection: "trace" or "det" of the fused covariance is minimised.
    ci_criterion: str = "trace"
    # Constant-velocity target tracker (white-acceleration process noise).
    tracker_accel_std_mps2: float = 1.0
    tracker_initial_velocity_std_mps: float = 10.0
    # The track starts only from tracker_init_count mutually consistent observations
    # within tracker_init_window_us, from at least two sources when two sources observe
    # the target in that window, and starts again from the next such group after
    # tracker_reinit_after consecutive rejections.
    tracker_init_count: int = 2
    tracker_init_window_us: int = 10_000_000
    tracker_reinit_after: int = 8

    def __post_init__(self) -> None:
        checks: list[tuple[str, bool]] = [
            ("gate_confidence", 0.0 < self.gate_confidence < 1.0),
            ("fuse_confidence", 0.0 < self.fuse_confidence < 1.0),
            ("gate_max_steps", self.gate_max_steps >= 1),
            ("gate_block_confidence", 0.0 < self.gate_block_confidence < 1.0),
            ("trust_alpha", 0.0 < self.trust_alpha < 1.0),
            ("trust_rejection_base_rate", 0.0 < self.trust_rejection_base_rate < 1.0),
            ("trust_min_gated", self.trust_min_gated >= 1),
            ("trust_min_keys", self.trust_min_keys >= 1),
            ("trust_minority_base_rate", 0.0 < self.trust_minority_base_rate < 1.0),
            ("trust_equivocation_base_rate", 0.0 < self.trust_equivocation_base_rate < 1.0),
            ("trust_consistency_scale", self.trust_consistency_scale >= 1.0),
            ("conflict_min_fraction", 0.0 < self.conflict_min_fraction <= 1.0),
            ("conflict_min_sources", self.conflict_min_sources >= 1),
            ("max_future_us", self.max_future_us >= 0),
            ("symmetry_rtol", self.symmetry_rtol >= 0.0),
            ("max_condition", self.max_condition > 1.0),
            ("ci_criterion", self.ci_criterion in ("trace", "det")),
            ("tracker_accel_std_mps2", self.tracker_accel_std_mps2 > 0.0),
            ("tracker_initial_velocity_std_mps", self.tracker_initial_velocity_std_mps > 0.0),
            ("tracker_init_count", self.tracker_init_count >= 2),
            ("tracker_init_window_us", self.tracker_init_window_us > 0),
            ("tracker_reinit_after", self.tracker_reinit_after >= 1),
        ]
        for name, ok in checks:
            if not ok:
                raise ConfigError(f"fusion.{name}={getattr(self, name)!r} is out of range")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def with_overrides(self, values: Mapping[str, object]) -> FusionConfig:
        """A copy with fields set by name; strings ("0.99", "12") are converted to the
        field's type. Unknown names and bad values raise ConfigError naming the field."""
        types = {f.name: f.type for f in fields(self)}
        changes: dict[str, object] = {}
        for name, raw in values.items():
            if name not in types:
                raise ConfigError(f"fusion.{name} is not a setting; known: "
                                  f"{', '.join(types)}")
            kind = {"float": float, "int": int, "str": str}[str(types[name])]
            try:
                changes[name] = kind(raw) if isinstance(raw, str) or kind is float else raw
            except ValueError as exc:
                raise ConfigError(f"fusion.{name}={raw!r} is not of type {kind.__name__}") from exc
            if not isinstance(changes[name], kind) or isinstance(changes[name], bool):
                raise ConfigError(f"fusion.{name}={raw!r} is not of type {kind.__name__}")
        return replace(self, **changes)  # type: ignore[arg-type]
