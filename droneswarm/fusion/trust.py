"""Trust: whole-history tests per source, and the quarantine decision with its numbers.

Evidence per source is summed over keys (evaluation.EVIDENCE, integers, so the totals do
not depend on the order of the keys). Four one-sided tests, each a p-value:
 - rejections: r of n tested rows rejected, against Binomial(n, trust_rejection_base_rate)
   (the gate's false-alarm rate plus model error), n >= trust_min_gated;
 - consistency: the sum of the chi-squared distances of its blocks from the other
   sources' fusion, divided by an allowance for covariances that are off, against
   chi-squared with the summed degrees of freedom, on at least trust_min_keys keys (finds
   a small bias claimed precisely). The allowance is measured, not assumed: the pooled
   ratio (sum of distances / sum of dof) of the OTHER sources still in at this level,
   never below trust_consistency_scale. Where every drone's covariances are off by the
   same factor (one detector, one noise model) the fleet shows it and the test allows
   it; where they are right, the test keeps the power of the exact chi-squared test (a
   fixed 1.5 allowance cost a drifting or intermittent liar with 2 observations per
   landmark its detection: 150 dof cannot tell 2x from 1.5x at 1e-4);
 - minority: keys where it is the minority cluster of a conflict, against
   Binomial(keys, trust_minority_base_rate), at least trust_min_keys keys;
 - equivocation: ids it sent with two contents, against Binomial(ids,
   trust_equivocation_base_rate).
A source is flagged when its smallest p-value is below trust_alpha. The ledger quarantines
one source at a time, the most significant first, and re-runs the tests without it (the
liar's pull on the others' fusion goes with it), so honest sources are not blamed for the
distortion a liar caused; a source quarantined before the liar whose evidence was only its
disagreement with that liar is released once its own tests, re-run without the liar, are
no longer significant (levels.py). Nothing is sticky: the tests run on the whole history
every time, so a burst early in a flight is outweighed by the good data that follows.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import bdtrc, chdtrc

from droneswarm.fusion.config import FusionConfig
from droneswarm.fusion.evaluation import (
    D2_SCALE,
    E_ACCEPTED,
    E_BLOCKS,
    E_CONFLICTING,
    E_D2Q,
    E_DOF,
    E_MINORITY,
    E_PRESENT,
    E_REJECTED,
    E_TESTED,
    EVIDENCE,
)
from droneswarm.stats import binom_logsf, chi2_logsf

TESTS = ("rejections", "consistency", "minority", "equivocation")


@dataclass(frozen=True)
class SourceTests:
    """The numbers behind one source's trust: totals and the log10 p-value of each test
    (0.0 where the minimum sample is not reached)."""

    tested: int
    rejected: int
    accepted: int
    conflicting: int
    consistency_d2: float
    consistency_dof: int
    consistency_scale: float  # the allowance the distances were divided by
    keys_tested: int
    minority_keys: int
    keys_present: int
    equivocated: int
    ids: int
    log10_p: tuple[float, float, float, float]

    @property
    def worst(self) -> tuple[float, str]:
        lp = self.log10_p
        i = min(range(len(lp)), key=lp.__getitem__)  # the first smallest, as np.argmin
        return lp[i], TESTS[i]

    def describe(self, cfg: FusionConfig) -> str:
        lp = self.log10_p
        return (f"{self.rejected} of {self.tested} tested contributions rejected by the "
                f"chi-squared gate (expected {cfg.trust_rejection_base_rate:.1%}, "
                f"log10 p={lp[0]:.1f}); consistency with the other sources: chi2 "
                f"{self.consistency_d2:.1f} over {self.consistency_dof} dof on "
                f"{self.keys_tested} keys, allowance {self.consistency_scale:.2f} "
                f"(log10 p={lp[1]:.1f}); minority of a conflict "
                f"on {self.minority_keys} of {self.keys_present} keys (log10 p={lp[2]:.1f}); "
                f"{self.equivocated} of {self.ids} ids equivocated (log10 p={lp[3]:.1f})")


def totals(n_src: int) -> np.ndarray:
    return np.zeros((n_src, len(EVIDENCE)), dtype=np.int64)


def _log10(sf: np.ndarray, exact: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """log10 of survival probabilities; where they underflow, exact() gives the log."""
    out = np.zeros(sf.shape)
    small = sf < 1e-300
    with np.errstate(divide="ignore"):
        out[~small] = np.log10(sf[~small])
    if small.any():
        out[small] = exact(small) / math.log(10)
    return np.minimum(out, 0.0)


def _log10_binom_sf(r: np.ndarray, n: np.ndarray, p: float, ok: np.ndarray) -> np.ndarray:
    """log10 P(X >= r), X ~ Binomial(n, p); 0 where not ok or r == 0. The ufunc (fast)
    first; scipy.stats' logsf (droneswarm.stats) only where that underflows."""
    out = np.zeros(r.shape)
    use = np.flatnonzero(ok & (r > 0))
    if use.size:
        k, m = r[use] - 1, n[use]
        out[use] = _log10(bdtrc(k, m, p), lambda s: binom_logsf(k[s], m[s], p))
    return out


def allowance(d2: np.ndarray, dof: np.ndarray, out: frozenset[int], floor: float,
              ) -> np.ndarray:
    """(n_src,) the consistency allowance of each source: the pooled distance per dof of
    the other sources not in `out`, at least `floor`."""
    inn = np.ones(d2.shape[0], dtype=bool)
    if out:
        inn[list(out)] = False
    d2_in, dof_in = np.where(inn, d2, 0.0), np.where(inn, dof, 0)
    d2_o, dof_o = d2_in.sum() - d2_in, dof_in.sum() - dof_in
    with np.errstate(invalid="ignore", divide="ignore"):
        pooled = np.where(dof_o > 0, d2_o / np.maximum(dof_o, 1), 0.0)
    return np.maximum(pooled, floor)


def tests(tot: np.ndarray, equivocated: np.ndarray, ids: np.ndarray, cfg: FusionConfig,
          out: frozenset[int] = frozenset()) -> list[SourceTests]:
    """Per source code: the four tests on totals (n_src, len(EVIDENCE)); `out`: the
    sources quarantined at this level (left out of the consistency allowance)."""
    n = tot.shape[0]
    tested, rej = tot[:, E_TESTED], tot[:, E_REJECTED]
    lp_r = _log10_binom_sf(rej, tested, cfg.trust_rejection_base_rate,
                           tested >= cfg.trust_min_gated)
    d2 = tot[:, E_D2Q] / D2_SCALE
    dof, keys = tot[:, E_DOF], tot[:, E_BLOCKS]
    lp_c = np.zeros(n)
    scale = allowance(d2, dof, out, cfg.trust_consistency_scale)
    use = (keys >= cfg.trust_min_keys) & (dof > 0)
    if use.any():
        x, f = d2[use] / scale[use], dof[use].astype(float)
        lp_c[use] = _log10(chdtrc(f, x), lambda s: chi2_logsf(x[s], f[s]))
    mino, present = tot[:, E_MINORITY], tot[:, E_PRESENT]
    lp_m = _log10_binom_sf(mino, present, cfg.trust_minority_base_rate,
                           present >= cfg.trust_min_keys)
    lp_e = _log10_binom_sf(equivocated, np.maximum(ids, equivocated),
                           cfg.trust_equivocation_base_rate, ids > 0)
    return [SourceTests(int(tested[c]), int(rej[c]), int(tot[c, E_ACCEPTED]),
                        int(tot[c, E_CONFLICTING]), float(d2[c]), int(dof[c]), float(scale[c]),
                        int(keys[c]),
                        int(mino[c]), int(present[c]), int(equivocated[c]), int(ids[c]),
                        (float(lp_r[c]), float(lp_c[c]), float(lp_m[c]), float(lp_e[c])))
            for c in range(n)]


def next_quarantine(found: list[SourceTests], out: frozenset[int], rank: np.ndarray,
                    cfg: FusionConfig) -> int | None:
    """The most significant flagged source not yet out (lowest rank on ties), or None.
    At least one source always stays in."""
    if len(out) + 1 >= len(found):
        return None
    limit = math.log10(cfg.trust_alpha)
    best: tuple[float, int] | None = None
    for c, t in enumerate(found):
        if c in out:
            continue
        lp, _name = t.worst
        if lp < limit and (best is None or (lp, int(rank[c])) < (best[0], int(rank[best[1]]))):
            best = (lp, c)
    return None if best is None else best[1]


def next_step(found: list[SourceTests], out: frozenset[int], rank: np.ndarray,
              cfg: FusionConfig) -> int | None:
    """The next change of the quarantined set `out`: the most significant flagged source
    still in (next_quarantine); else, of the quarantined sources whose tests at this level
    (their rows tested against the sources still in) are no longer significant, the least
    significant one, to release (lowest rank on ties); None: the set is settled."""
    add = next_quarantine(found, out, rank, cfg)
    if add is not None:
        return add
    limit = math.log10(cfg.trust_alpha)
    best: tuple[float, int, int] | None = None
    for c in sorted(out):
        lp, _name = found[c].worst
        if lp >= limit and (best is None or (-lp, int(rank[c])) < (best[0], best[1])):
            best = (-lp, int(rank[c]), c)
    return None if best is None else best[2]


def evidence_text(t: SourceTests, faulty: bool, cfg: FusionConfig) -> str:
    lp, name = t.worst
    head = (f"quarantined: the {name} test is significant (log10 p={lp:.1f} < "
            f"{math.log10(cfg.trust_alpha):.1f}); " if faulty else "")
    return head + t.describe(cfg)
