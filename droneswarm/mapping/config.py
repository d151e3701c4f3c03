"""MappingConfig: every threshold of local mapping, alignment, PCM and the merge, in one place.

Defaults suit the GPS-denied drone case (NED metres, gravity-aligned local frames whose yaw
and origin are unknown). The pose-graph benchmark overrides a few of them per dataset.
"""

from __future__ import annotations

from dataclasses import dataclass

from droneswarm.errors import ConfigError

ROBUST_KERNELS = ("none", "dcs")


@dataclass(frozen=True)
class MappingConfig:
    """Typed, flat configuration of droneswarm.mapping (units in the names)."""

    # -- keyframe selection (LocalMap) --
    keyframe_distance_m: float = 2.0
    keyframe_angle_rad: float = 0.35
    keyframe_interval_us: int = 5_000_000
    # -- odometry edge noise when the caller gives none: sigma grows with distance --
    odom_sigma_m_per_m: float = 0.02
    odom_sigma_rad_per_m: float = 0.002
    odom_min_sigma_m: float = 0.01
    odom_min_sigma_rad: float = 0.002
    tilt_sigma_rad: float = 0.01  # roll / pitch of odometry edges (gravity is observed)
    # -- frames --
    gravity_aligned: bool = True  # local frames differ by yaw + shift only (4 DOF)
    anchor_sigma_m: float = 1e-4  # prior on the reference drone's first keyframe
    anchor_sigma_rad: float = 1e-5
    # -- PCM-style pairwise consistency and alignment (gates from covariances + drift) --
    pcm_k_sigma: float = 4.0  # gates are this many sigma of the data's own variances
    pcm_gate_m: float = 0.05  # floors of those gates (exact data still has rounding)
    pcm_gate_rad: float = 0.005
    min_alignment_support: int = 1  # constraints in a hypothesis (one closure fixes a frame)
    alignment_hypotheses: int = 3  # consensus sets tried per drone pair
    quarantine_fraction: float = 0.5  # a drone passing fewer of its tag groups is cut off
    quarantine_min_passed: int = 4  # ... unless at least this many pass
    # -- robust back end --
    robust_kernel: str = "none"  # "none" or "dcs" on inter-robot factors (see README)
    dcs_phi: float = 10.0
    chi2_quantile: float = 0.9999  # verification gate per inter-robot constraint
    verify_rounds: int = 5  # rounds of the prune phase
    grow_rounds: int = 20  # at most, of the grow phase (it ends when nothing changes)
    retest_with_drift: bool = True  # rejected closures re-tested with the estimate's drift
    # ... and against a solve with the likeliest under DCS, up to this many times (0: off);
    # it recovers manhattan (1.3 m -> 0.017 m) and FR079 K=5 (0.20 m -> 0) (bench/posegraph.py)
    probe_rounds: int = 3
    # a closure passing the probe must also agree (PCM, at the estimate without it) with
    # another that passes (the drone pair's drift between them allowed) or, with
    # probe_support, with an accepted closure of the same drone pair (no drift allowed): a
    # lone random closure the DCS solve bent the map towards is not admitted (intel K=3
    # p=0.7: 0.17-0.50 m without this check)
    probe_confirm: bool = True
    probe_support: bool = True
    probe_min: int = 20  # candidates per probe at least (at most: the accepted closures)
    # ... and at most this many per pose of the graph: each candidate is a long-range edge
    # in the probe's solve, and hundreds of random ones make its factorisation dense
    # (parking-garage K=3 p=0.5: 3,138 candidates, one 5-iteration solve 32 s of 34)
    probe_max_per_pose: float = 0.1
    # ... and of those, the probe's solve holds the ones whose DCS weight at its estimate
    # is at least this, for the residual weighed by the closure's loosest precision
    # (MergeProblem.loose_closure_chi2 <= dcs_phi * (2 / sqrt(w) - 1): 1990 at the
    # defaults), in tiers: a candidate joins when an earlier tier's solve brings it
    # there, up to probe_tiers solves. A candidate far outside pulls nothing under DCS
    # but is still a long-range edge of the factorisation (torus3D K=5 p=0.5: 387
    # candidates, 8 of them near the gate, one 5-iteration solve 5.7 s)
    probe_min_dcs_weight: float = 1e-4
    # ... that reach judged at the data's residual scale: times the closure gate's
    # tightening (gate_pose / nominal gate, 1 when the stated covariances are right)
    probe_reach_scaled: bool = True
    probe_tiers: int = 4
    # LM iterations of each of the probe's DCS solves (alone, 10 took manhattan K=5 p=0.3's
    # precision from 0.974 to 0.987; with probe_plain, 5 and 10 give the same merges)
    probe_iterations: int = 5
    # ... and the candidates the DCS solve left over the gate that agree (as probe_confirm
    # asks) are solved once more at full weight with the accepted set (MapMerger._probe_plain)
    probe_plain: bool = True
    # ... and so are candidates beyond the DCS reach that at least this many others of
    # their drone pair agree with, no drift allowed between them (a revisit closed by
    # several closures at once; 0: off, the default). The DCS solve cannot pull them
    # (gtsam's w20000 K=3 p 0: 13 adjacent true closures at chi2 1.1e4-1.6e4), but the
    # second start below brings them back there too, and at 2 a random closure agreeing
    # with true ones got into city10000 K=3 p 0.5 / 0.7 (1.26 -> 6.49 m, 7.55 -> 14.1 m)
    probe_far_agree: int = 0
    leave_one_out: bool = False  # accepted closures must be predicted by the others
    # once the accepted set settles (batch merges), the accepted closure the others predict
    # worst (deleted-residual chi2) is dropped while it fails the closure gate, up to this
    # many times (0: off): a closure that alone closes its cycle bends the estimate until
    # its own chi2 passes (gtsam's pose2example, noisyToyGraph; README)
    snoop_rounds: int = 10
    snoop_min_chi2: float = 0.1  # ... examining closures above this fraction of the gate
    adaptive_gate: bool = True  # gates follow the residual scale of the consensus set
    adaptive_gate_factor: float = 10.0
    adaptive_gate_min: int = 30
    # the grow phase gates at the residual scale the consensus set shows (opt-in): keeps
    # outliers out of graphs whose covariances overstate the noise (gtsam's w100: ATE
    # 0.98-3.04 m -> 0 median at K=3), but costs intel K=5 a true closure (precision 1 -> 0
    # at p 0), so it is off by default
    grow_gate_calibrated: bool = False
    # the closure gates (PCM's fallback scale, the grow gate, the prune gate's baseline)
    # follow the residual scale of the drones' own graphs (droneswarm.mapping.own_scale):
    # an upper bound of their variance factor at `own_scale_confidence`, at least
    # `own_scale_floor`, only with `own_scale_min_dof` redundant dof; the grow gate allows
    # adaptive_gate_factor times that scale, as the prune phase does. It only tightens, and
    # only where the drones' own loops show covariances stated looser than their noise:
    # gtsam's w100 ATE max 2.4-6.0 m -> 0-0.62 m, city10000 K=3 p 0.3 34 -> 3.8 m;
    # parking-garage (~17,000x looser, the factor at its floor) K=3 p 0.7 0.098 -> 0.010 m
    # for 15% more CPU; 11 other graphs keep every digit (README). Turn it off when the
    # inter-robot closures come from a noisier sensor than the drones' own loops.
    # Flights are unchanged: a drone's own graph there has no closures (no redundancy).
    own_scale_gates: bool = True
    own_scale_min_dof: int = 6
    own_scale_confidence: float = 0.99
    own_scale_floor: float = 1e-4
    # where the own graphs measure nothing (no own loops), the factor is learnt from the
    # tightest large cluster of one drone pair's closures (droneswarm.mapping.pair_scale),
    # a pair with at least pair_scale_min_closures of them, and applied only when it is at
    # most pair_scale_max_factor (the estimate errs wide by a few times, so a factor near
    # 1 says nothing: kitti_00's 0.41 cost it a true closure): gtsam's w100_30 at p 0.3
    # 1.9 m -> 0 (10 of 10 seeds), a synthetic loose graph without own loops (README)
    pair_scale_gates: bool = True
    pair_scale_min_closures: int = 8
    pair_scale_max_factor: float = 0.1
    trust_intra_closures: bool = True  # a drone's own loop closures are known inliers
    refine_local: bool = True  # optimize each drone's own graph before aligning frames
    # -- optimizers --
    lm_max_iterations: int = 100
    lm_continuations: int = 3  # more LM runs from the best estimate when it hits the cap
    lm_relative_error_tol: float = 1e-7
    # ... of a verification round's full solve (the set is settled on it; the answer is then
    # solved to lm_relative_error_tol): GTSAM's default. At 1e-7 one cubicle K=5 round crept
    # 97.942 -> 97.918 over 202 iterations, 40 s of an 86 s merge, for a set the probe
    # then grew by 70%
    lm_round_tol: float = 1e-5
    lm_round_iterations: int = 5  # per verification round (and probe); the settled set is
    # solved out in full
    # the batch answer is also solved from a chordal start of the accepted graph and that
    # one kept when its error is lower by more than this fraction of it (of 1 at least;
    # 0 < margin < 1), when an odometry edge fails the pose gate at the converged answer
    # (MapMerger._strain; pose graphs only; mapping.solver.chordal_second_start)
    second_start: bool = True
    second_start_margin: float = 1e-3
    isam_relinearize_threshold: float = 0.01
    isam_extra_updates: int = 3
    compute_marginals: bool = True

    def __post_init__(self) -> None:
        positive = (
            "keyframe_distance_m", "keyframe_angle_rad", "keyframe_interval_us",
            "odom_min_sigma_m", "odom_min_sigma_rad", "tilt_sigma_rad", "anchor_sigma_m",
            "anchor_sigma_rad", "pcm_gate_m", "pcm_gate_rad", "pcm_k_sigma", "dcs_phi",
            "lm_max_iterations", "lm_relative_error_tol", "isam_relinearize_threshold",
            "lm_round_tol",
            "probe_max_per_pose", "own_scale_floor", "probe_min_dcs_weight",
        )
        for name in positive:
            if not float(getattr(self, name)) > 0.0:
                raise ConfigError(f"MappingConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("odom_sigma_m_per_m", "odom_sigma_rad_per_m"):
            if not float(getattr(self, name)) >= 0.0:
                raise ConfigError(f"MappingConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.robust_kernel not in ROBUST_KERNELS:
            raise ConfigError(
                f"MappingConfig.robust_kernel must be one of {ROBUST_KERNELS}, "
                f"got {self.robust_kernel!r}"
            )
        if not 0.5 < self.own_scale_confidence < 1.0:
            raise ConfigError(f"MappingConfig.own_scale_confidence must be in (0.5, 1), "
                              f"got {self.own_scale_confidence}")
        if not self.probe_min_dcs_weight <= 1.0:
            raise ConfigError(f"MappingConfig.probe_min_dcs_weight must be <= 1, "
                              f"got {self.probe_min_dcs_weight}")
        if not 0.0 < self.pair_scale_max_factor <= 1.0:
            raise ConfigError(f"MappingConfig.pair_scale_max_factor must be in (0, 1], "
                              f"got {self.pair_scale_max_factor}")
        if not self.own_scale_floor <= 1.0:
            raise ConfigError(f"MappingConfig.own_scale_floor must be <= 1, "
                              f"got {self.own_scale_floor}")
        if not 0.0 <= self.snoop_min_chi2 < 1.0:
            raise ConfigError(f"MappingConfig.snoop_min_chi2 must be in [0, 1), "
                              f"got {self.snoop_min_chi2}")
        if not 0.0 < self.second_start_margin < 1.0:
            raise ConfigError(f"MappingConfig.second_start_margin must be in (0, 1), "
                              f"got {self.second_start_margin}")
        if int(self.probe_far_agree) < 0:
            raise ConfigError(f"MappingConfig.probe_far_agree must be >= 0, "
                              f"got {self.probe_far_agree}")
        if int(self.snoop_rounds) < 0:
            raise ConfigError(f"MappingConfig.snoop_rounds must be >= 0, got {self.snoop_rounds}")
        if not 0.5 < self.chi2_quantile < 1.0:
            raise ConfigError(f"MappingConfig.chi2_quantile must be in (0.5, 1), "
                              f"got {self.chi2_quantile}")
        for name in ("min_alignment_support", "verify_rounds", "alignment_hypotheses",
                     "quarantine_min_passed", "lm_continuations", "grow_rounds",
                     "lm_round_iterations", "own_scale_min_dof", "pair_scale_min_closures",
                     "probe_tiers", "probe_iterations"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"MappingConfig.{name} must be >= 1, got {getattr(self, name)}")
