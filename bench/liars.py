"""Liar suite: how the ledger holds up against liars, forgers and bursts.

Five drones (seven in one kind) observe 50 landmarks (2 or 10 observations per drone and
landmark, in rounds, so a drone's seqs follow time). Honest drones have an isotropic noise
std drawn in [0.3, 0.6] m and claim it. One case per row; each is run over seeds and
printed as a table:
  fused / honest: RMSE of the ledger's beliefs over the RMSE of the oracle, the information
                  sum of the honest drones' good observations (target <= 1.05 for every
                  minority case);
  liar flagged:   seeds where every liar was quarantined (forger: every forged id reported
                  as an equivocation) (target: all);
  honest flagged: honest drones quarantined, summed over seeds (target: 0);
  conflicts:      median number of landmarks reported in conflict (majority colluders:
                  target >= half of them, the disagreement is reported, not hidden).
Three groups of kinds, so that what was tuned on is reported apart from what was not:
  issue:   the eight kinds of issue 12 (the trust settings were first tuned on seeds 0-4);
  tuned:   drifting bias and a liar on 20% of the landmarks (the per-source tests' power
           was reworked on these, seeds 0-9);
  checked: kinds written before that rework and never tuned on: over-confident honest
           mean, intermittent liar, a claimed covariance wrong on one axis, a copier of
           another drone's estimates plus an offset, two liars of seven with different
           biases, honest for half the flight and then gross.

Run: .venv/bin/python bench/liars.py [--seeds N] [--quick] [--group issue|tuned|checked]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

from droneswarm.fusion import Ledger

N_DRONES, N_LM = 5, 50


@dataclass
class Case:
    name: str
    liars: tuple[int, ...]  # drones that should be quarantined
    majority: bool = False  # the liars are the majority: expect conflicts, not a fix
    forger: bool = False
    group: str = "issue"  # issue, tuned or checked (see the module docstring)
    n_drones: int = N_DRONES


CASES = [
    Case("gross confident", (5,)),
    Case("subtle confident", (5,)),
    Case("honest about its noise", ()),
    Case("honest-then-biased", (5,)),
    Case("early burst", ()),
    Case("two colluders", (4, 5)),
    Case("majority colluders", (3, 4, 5), majority=True),
    Case("forger of drone 1's ids", (), forger=True),
    Case("drifting bias", (5,), group="tuned"),
    Case("liar on 20% of landmarks", (5,), group="tuned"),
    Case("over-confident honest mean", (5,), group="checked"),
    Case("intermittent liar", (5,), group="checked"),
    Case("claim wrong on one axis", (5,), group="checked"),
    Case("copier of drone 1 plus offset", (5,), group="checked"),
    Case("two liars of seven", (6, 7), group="checked", n_drones=7),
    Case("honest-then-gross", (5,), group="checked"),
]
GROUPS = ("issue", "tuned", "checked")


@dataclass
class Run:
    ratio: float
    liar_flagged: bool
    honest_flagged: int
    conflicts: int
    seconds: float


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def simulate(case: Case, n_obs: int, seed: int) -> Run:
    rng = np.random.default_rng(1000 * seed + n_obs)
    truth = rng.uniform(-50, 50, (N_LM, 3))
    sig = rng.uniform(0.3, 0.6, N_DRONES + 1)
    collude_dir = _unit(rng)
    if case.n_drones > N_DRONES:  # drawn after the five drones' so those stay the same
        sig = np.r_[sig, rng.uniform(0.3, 0.6, case.n_drones - N_DRONES)]
    copied = np.zeros(0)
    ledger = Ledger()
    good: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # oracle rows: lm, mean, var
    lm = np.tile(np.arange(N_LM), n_obs)  # rounds: every landmark once per round
    n = lm.size
    seq = np.arange(n)
    t_us = seq * 100_000
    t0 = time.perf_counter()
    for drone in range(1, case.n_drones + 1):
        s = np.full(n, sig[drone])
        claim = s.copy()
        err = rng.normal(size=(n, 3)) * s[:, None]
        bias = np.zeros((n, 3))
        faulty = np.zeros(n, dtype=bool)
        claim_axes = np.zeros((n, 3))
        liar = drone in case.liars
        name = case.name
        if liar and name == "gross confident":
            s[:], claim[:] = 0.05, 0.05
            err = rng.normal(size=(n, 3)) * 0.05
            bias[:] = 3.0 * _unit(rng)
        elif liar and name == "subtle confident":
            s[:], claim[:] = 0.05, 0.05
            err = rng.normal(size=(n, 3)) * 0.05
            bias[:] = 0.5 * _unit(rng)
        elif name == "honest about its noise" and drone == 5:
            s[:], claim[:] = 2.0, 2.0
            err = rng.normal(size=(n, 3)) * 2.0
        elif liar and name == "honest-then-biased":
            bias[n // 2:] = 2.0 * _unit(rng)
        elif name == "early burst" and drone == 5:
            burst = rng.choice(10, 5, replace=False)
            bias[burst] = 50.0 * np.array([_unit(rng) for _ in range(5)])
            faulty[burst] = True
        elif liar and name in ("two colluders", "majority colluders"):
            s[:], claim[:] = 0.1, 0.1
            err = rng.normal(size=(n, 3)) * 0.1
            bias[:] = 2.0 * collude_dir
        elif liar and name == "drifting bias":
            claim[:] = s
            bias[:] = np.linspace(0, 1.5, n)[:, None] * _unit(rng)
        elif liar and name == "over-confident honest mean":
            claim[:] = s / 5.0
        elif liar and name == "liar on 20% of landmarks":
            targets = rng.random(N_LM) < 0.2
            bias[targets[lm]] = 3.0 * _unit(rng)
        elif liar and name == "intermittent liar":
            # 1 m off in every other window of n/8 rows (of time), honest in between
            window = np.arange(n) // max(1, n // 8)
            bias[window % 2 == 1] = 1.0 * _unit(rng)
        elif liar and name == "claim wrong on one axis":
            # noise isotropic at its std, claims a tenth of it on one axis
            claim_axes = np.tile(s[:, None], (1, 3))
            claim_axes[:, int(rng.integers(3))] /= 10.0
        elif liar and name == "copier of drone 1 plus offset":
            # sends drone 1's means shifted by 1 m, with drone 1's claimed std
            s[:], claim[:] = sig[1], sig[1]
            err = copied - truth[lm]
            bias[:] = 1.0 * _unit(rng)
        elif liar and name == "two liars of seven":
            bias[:] = (1.0 if drone == 6 else 2.0) * _unit(rng)
        elif liar and name == "honest-then-gross":
            s[n // 2:], claim[n // 2:] = 0.05, 0.05
            err[n // 2:] = rng.normal(size=(n - n // 2, 3)) * 0.05
            bias[n // 2:] = 10.0 * _unit(rng)
        means = truth[lm] + err + bias
        if drone == 1:
            copied = means.copy()
        covs = np.zeros((n, 3, 3))
        covs[:, [0, 1, 2], [0, 1, 2]] = (claim ** 2)[:, None]
        if liar and name == "claim wrong on one axis":
            covs[:, [0, 1, 2], [0, 1, 2]] = claim_axes ** 2
        ledger.add_arrays(drone, seq, t_us, [("tag", int(k)) for k in lm], means, covs)
        if not liar:
            ok = ~faulty
            good.append((lm[ok], means[ok], (s[ok] ** 2)))
    forged: list[int] = []
    if case.forger:
        forged = sorted(rng.choice(n, 5, replace=False).tolist())
        f = np.array(forged)
        means = truth[lm[f]] + 20.0 * np.array([_unit(rng) for _ in f])
        covs = np.tile(np.eye(3) * 0.05 ** 2, (f.size, 1, 1))
        ledger.add_arrays(1, f, t_us[f], [("tag", int(k)) for k in lm[f]], means, covs)
    beliefs = ledger.beliefs()
    trust = ledger.trust()
    elapsed = time.perf_counter() - t0
    # Oracle: information sum of the honest drones' good rows (isotropic variances).
    info = np.zeros(N_LM)
    vec = np.zeros((N_LM, 3))
    for k, m, v in good:
        np.add.at(info, k, 1.0 / v)
        np.add.at(vec, k, m / v[:, None])
    oracle = vec / info[:, None]
    fused = np.array([beliefs[("tag", k)].mean if ("tag", k) in beliefs else
                      np.full(3, np.nan) for k in range(N_LM)])
    have = np.isfinite(fused).all(axis=1)
    rmse = float(np.sqrt(np.mean(np.sum((fused[have] - truth[have]) ** 2, axis=1))))
    if not have.all():
        rmse = float("inf")
    ref = float(np.sqrt(np.mean(np.sum((oracle - truth) ** 2, axis=1))))
    q = {s for s, t in trust.items() if t.faulty}
    if case.forger:
        flagged = set(ledger.equivocated_ids()) == {(1, i) for i in forged}
    else:
        flagged = set(case.liars) <= q
    honest = len(q - set(case.liars))
    conflicts = sum(1 for b in beliefs.values() if b.in_conflict)
    return Run(rmse / ref, flagged, honest, conflicts, elapsed)


def row(case: Case, n_obs: int, seeds: list[int]) -> tuple[str, bool]:
    runs = [simulate(case, n_obs, s) for s in seeds]
    ratios = np.array([r.ratio for r in runs])
    flagged = sum(r.liar_flagged for r in runs)
    honest = sum(r.honest_flagged for r in runs)
    conflicts = int(np.median([r.conflicts for r in runs]))
    secs = float(np.median([r.seconds for r in runs]))
    if case.majority:
        ok = conflicts >= N_LM // 2
    else:
        ok = bool(ratios.max() <= 1.05) and flagged == len(runs) and honest == 0
    if not case.liars and not case.forger:
        flagged_txt = "-"
    else:
        missed = [s for s, r in zip(seeds, runs, strict=True) if not r.liar_flagged]
        flagged_txt = f"{flagged}/{len(runs)}" + (
            f" (missed seeds {', '.join(map(str, missed))})" if missed and not case.majority
            else "")
    text = (f"| {case.name} | {n_obs} | {np.median(ratios):.3f} / {ratios.max():.3f} | "
            f"{flagged_txt} | {honest} | {conflicts} | {secs * 1e3:.0f} | "
            f"{'yes' if ok else '**no**'} |")
    return text, ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="seeds 0-1 only")
    ap.add_argument("--group", choices=GROUPS, action="append",
                    help="only these groups (repeatable; default: all)")
    ap.add_argument("--case", action="append", help="only cases whose name contains this")
    args = ap.parse_args()
    n_seeds = 2 if args.quick else args.seeds
    half = max(1, n_seeds // 2)
    design, check, every = list(range(half)), list(range(half, n_seeds)), list(range(n_seeds))
    header = ("| case | obs/lm | fused / honest RMSE (median / worst) | liar flagged | "
              "honest flagged | conflicts (median) | ms per run | target met |\n"
              "|---|---|---|---|---|---|---|---|")
    splits = [("issue", f"issue kinds, design set (first tuned on): seeds {design[0]}-"
               f"{design[-1]}", design),
              ("issue", f"issue kinds, check set: seeds {check[0]}-{check[-1]}" if check
               else "", check),
              ("tuned", f"tuned kinds (the tests' power reworked on these): seeds 0-"
               f"{n_seeds - 1}", every),
              ("checked", f"checked kinds, never tuned on: seeds 0-{n_seeds - 1}", every)]
    misses = 0
    for group, title, seeds in splits:
        if not seeds or (args.group and group not in args.group):
            continue
        cases = [c for c in CASES if c.group == group and (
            not args.case or any(w in c.name for w in args.case))]
        if not cases:
            continue
        print(f"\n{title}\n{header}")
        for case in cases:
            for n_obs in (2, 10):
                text, ok = row(case, n_obs, seeds)
                misses += not ok
                print(text, flush=True)
    print(f"\n{misses} rows miss their target")


if __name__ == "__main__":
    main()
