"""Fusion benchmark: ledger throughput with gating vs the textbook numpy loop, belief query
latency, and the consistency (NEES) of fused estimates over seeded Monte-Carlo runs.

Run: .venv/bin/python bench/fusion.py [--quick]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from scipy.stats import chi2

from droneswarm.fusion import Contribution, Ledger

N_SOURCES = 8


def make_stream(n: int, n_landmarks: int, seed: int) -> dict[str, np.ndarray | list[object]]:
    """n contributions round-robin over landmarks and sources; source 8 lies (+5 m)."""
    rng = np.random.default_rng(seed)
    truths = rng.uniform(-50, 50, (n_landmarks, 3))
    lm = np.arange(n) % n_landmarks
    src = (np.arange(n) // n_landmarks) % N_SOURCES + 1
    var = rng.uniform(0.05, 1.0, (n, 3))
    covs = np.zeros((n, 3, 3))
    covs[:, [0, 1, 2], [0, 1, 2]] = var
    covs[:, 0, 1] = covs[:, 1, 0] = 0.3 * np.sqrt(var[:, 0] * var[:, 1])
    means = truths[lm] + rng.normal(size=(n, 3)) * np.sqrt(var)
    means[src == N_SOURCES, 0] += 5.0
    seq = np.zeros(n, dtype=np.int64)
    for s in range(1, N_SOURCES + 1):
        m = src == s
        seq[m] = np.arange(int(m.sum()))
    return {"lm": lm, "src": src, "seq": seq, "means": means, "covs": covs,
            "keys": [("tag", int(k)) for k in lm]}


def baseline(data: dict[str, np.ndarray | list[object]], n_landmarks: int) -> float:
    """The textbook code: invert and sum per contribution, then solve per landmark."""
    means, covs, lm = data["means"], data["covs"], data["lm"]
    assert isinstance(means, np.ndarray) and isinstance(covs, np.ndarray)
    assert isinstance(lm, np.ndarray)
    t0 = time.perf_counter()
    ysum = np.zeros((n_landmarks, 3, 3))
    yvec = np.zeros((n_landmarks, 3))
    for i in range(len(means)):
        y_mat = np.linalg.inv(covs[i])
        ysum[lm[i]] += y_mat
        yvec[lm[i]] += y_mat @ means[i]
    _est = [np.linalg.solve(ysum[k], yvec[k]) for k in range(n_landmarks)]
    return time.perf_counter() - t0


def ledger_arrays(data: dict[str, np.ndarray | list[object]], batch: int) -> tuple[float, Ledger]:
    ledger = Ledger()
    n = len(data["seq"])
    t0 = time.perf_counter()
    for a in range(0, n, batch):
        sl = slice(a, a + batch)
        ledger.add_arrays(data["src"][sl], data["seq"][sl], 0,  # type: ignore[arg-type,index]
                          data["keys"][sl], data["means"][sl], data["covs"][sl])  # type: ignore[index]
    ledger.beliefs()
    return time.perf_counter() - t0, ledger


def ledger_objects(data: dict[str, np.ndarray | list[object]], batch: int) -> float:
    cs = [Contribution.from_mean_cov(int(s), int(q), 0, k, m, c) for s, q, k, m, c in zip(
        data["src"], data["seq"], data["keys"], data["means"], data["covs"], strict=True)]
    ledger = Ledger()
    t0 = time.perf_counter()
    for a in range(0, len(cs), batch):
        ledger.add_many(cs[a: a + batch])
    ledger.beliefs()
    return time.perf_counter() - t0


def best_of(fn: Callable[[], float], reps: int) -> float:
    return min(fn() for _ in range(reps))


def throughput(n: int, reps: int) -> None:
    print(f"throughput: {n} contributions (3-D, 1/8 from a liar source +5 m), added in batches,"
          f" then every belief gated and fused; contributions/s, best of {reps}, same run")
    print(f"{'landmarks':>10} {'baseline':>10} {'arrays/1k':>10} {'x':>5} {'arrays/10k':>11} "
          f"{'x':>5} {'objects/1k':>11} {'x':>5}  quarantined")
    for n_lm in (1, 10, 1000):
        data = make_stream(n, n_lm, seed=n_lm)
        tb = best_of(lambda d=data, k=n_lm: baseline(d, k), reps)  # type: ignore[misc]
        ta = min(ledger_arrays(data, 1000)[0] for _ in range(reps))
        tc = min(ledger_arrays(data, 10_000)[0] for _ in range(reps))
        to = best_of(lambda d=data: ledger_objects(d, 1000), reps)  # type: ignore[misc]
        q = ledger_arrays(data, 10_000)[1].quarantined_sources()
        print(f"{n_lm:>10} {n / tb:>10,.0f} {n / ta:>10,.0f} {tb / ta:>5.1f} {n / tc:>11,.0f} "
              f"{tb / tc:>5.1f} {n / to:>11,.0f} {tb / to:>5.1f}  {q}")


def query_latency(n: int) -> None:
    data = make_stream(n, 1, seed=99)
    _t, ledger = ledger_arrays(data, 1000)
    key = ("tag", 0)
    times = []
    for _ in range(200):
        t0 = time.perf_counter()
        ledger.belief(key)
        times.append(time.perf_counter() - t0)
    cached = float(np.median(times))
    times = []
    for q in range(30):
        ledger.add(Contribution.from_mean_std(1, 1_000_000 + q, 0, key, [0.0, 0.0, 0.0], 1.0))
        t0 = time.perf_counter()
        b = ledger.belief(key)
        times.append(time.perf_counter() - t0)
    fresh = float(np.median(times))
    print(f"belief query, landmark with {b.n_accepted + b.n_rejected + b.n_quarantined} "
          f"contributions: cached {cached * 1e6:.1f} us, after one new contribution "
          f"(re-gate + fuse) {fresh * 1e3:.2f} ms (median)")


def nees(runs: int) -> None:
    """Average NEES of a landmark fused from 8 drones (gated), over seeded runs."""
    values = []
    for run in range(runs):
        rng = np.random.default_rng(10_000 + run)
        truth = rng.uniform(-10, 10, 3)
        ledger = Ledger()
        for s in range(8):
            a = rng.normal(size=(3, 3)) * 0.4
            cov = a @ a.T + np.diag(rng.uniform(0.1, 1.0, 3))
            ledger.add(Contribution.from_mean_cov(s, 0, 0, "lm", rng.multivariate_normal(
                truth, cov), cov))
        b = ledger.belief("lm")
        e = b.mean - truth
        values.append(float(e @ np.linalg.solve(b.cov, e)))
    avg = float(np.mean(values))
    lo, hi = chi2.ppf(0.025, 3 * runs) / runs, chi2.ppf(0.975, 3 * runs) / runs
    verdict = "inside" if lo <= avg <= hi else "OUTSIDE"
    print(f"NEES over {runs} seeded runs: average {avg:.3f}, 95% bounds [{lo:.3f}, {hi:.3f}] "
          f"-> {verdict}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes, one repetition")
    args = ap.parse_args()
    n, reps = (20_000, 1) if args.quick else (100_000, 5)
    throughput(n, reps)
    query_latency(10_000)
    nees(200)


if __name__ == "__main__":
    main()
