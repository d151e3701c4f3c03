"""Fusion benchmark: ledger throughput with gating against two ungated baselines (the
textbook Python loop and a vectorised numpy sum), the cost of a query after one new
contribution as a key grows, the cost of touching one key as the ledger grows, and the
consistency (NEES) of fused estimates over seeded Monte-Carlo runs.

Query and touch timings are wall clock (median and best) and this thread's CPU time
(median), which a loaded machine inflates less. Only the public API is used, so the same
script measures another checkout: PYTHONPATH=../other .venv/bin/python bench/fusion.py.

Run: .venv/bin/python bench/fusion.py [--quick] [--only query,touch,throughput,nees]
"""

from __future__ import annotations

import argparse
import os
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


def baseline_numpy(data: dict[str, np.ndarray | list[object]], n_landmarks: int) -> float:
    """Ungated and vectorised: batched inverses, per-landmark sums by bincount, solves."""
    means, covs, lm = data["means"], data["covs"], data["lm"]
    assert isinstance(means, np.ndarray) and isinstance(covs, np.ndarray)
    assert isinstance(lm, np.ndarray)
    t0 = time.perf_counter()
    y_mat = np.linalg.inv(covs)
    y_vec = np.einsum("nij,nj->ni", y_mat, means)
    ysum = np.stack([np.bincount(lm, weights=y_mat[:, i, j], minlength=n_landmarks)
                     for i in range(3) for j in range(3)], axis=1).reshape(-1, 3, 3)
    yv = np.stack([np.bincount(lm, weights=y_vec[:, i], minlength=n_landmarks)
                   for i in range(3)], axis=1)
    _est = np.linalg.solve(ysum, yv[:, :, None])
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
          f" then every belief gated and fused; contributions/s, best of {reps}, same run; "
          f"x = ledger / baseline")
    print(f"{'landmarks':>10} {'textbook':>10} {'numpy sum':>10} {'arrays/1k':>10} {'x loop':>6} "
          f"{'x numpy':>7} {'arrays/10k':>11} {'x loop':>6} {'x numpy':>7} {'objects/1k':>11} "
          f"{'x loop':>6}  quarantined")
    for n_lm in (1, 10, 1000):
        data = make_stream(n, n_lm, seed=n_lm)
        tb = best_of(lambda d=data, k=n_lm: baseline(d, k), reps)  # type: ignore[misc]
        tn = best_of(lambda d=data, k=n_lm: baseline_numpy(d, k), reps)  # type: ignore[misc]
        ta = min(ledger_arrays(data, 1000)[0] for _ in range(reps))
        tc = min(ledger_arrays(data, 10_000)[0] for _ in range(reps))
        to = best_of(lambda d=data: ledger_objects(d, 1000), reps)  # type: ignore[misc]
        q = ledger_arrays(data, 10_000)[1].quarantined_sources()
        print(f"{n_lm:>10} {n / tb:>10,.0f} {n / tn:>10,.0f} {n / ta:>10,.0f} {tb / ta:>6.2f} "
              f"{tn / ta:>7.3f} {n / tc:>11,.0f} {tb / tc:>6.2f} {tn / tc:>7.3f} "
              f"{n / to:>11,.0f} {tb / to:>6.2f}  {q}")


def one_key_ledger(n: int, outliers: float, seed: int) -> Ledger:
    """One landmark with n contributions from 8 sources; a share `outliers` of them 30 m
    off (spread over the sources)."""
    rng = np.random.default_rng(seed)
    var = rng.uniform(0.05, 1.0, (n, 3))
    covs = np.zeros((n, 3, 3))
    covs[:, [0, 1, 2], [0, 1, 2]] = var
    means = rng.normal(size=(n, 3)) * np.sqrt(var)
    out = rng.random(n) < outliers
    means[out] += rng.normal(size=(int(out.sum()), 3)) * 30.0
    ledger = Ledger()
    ledger.add_arrays(np.arange(n) % N_SOURCES + 1, np.arange(n) // N_SOURCES, 0, ("tag", 0),
                      means, covs)
    ledger.belief(("tag", 0))
    return ledger


def timed_queries(ledger: Ledger, key: object, reps: int, seq0: int,
                  ) -> tuple[float, float, float]:
    """(median, min, median thread CPU) seconds of belief(key) right after one new
    contribution to it."""
    times, cpu = [], []
    for q in range(reps):
        ledger.add(Contribution.from_mean_std(1, seq0 + q, 0, key, [0.0, 0.0, 0.0], 1.0))
        t0, c0 = time.perf_counter(), time.thread_time()
        ledger.belief(key)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return float(np.median(times)), float(np.min(times)), float(np.median(cpu))


def query_after_one_add(sizes: tuple[int, ...], reps: int) -> None:
    print("\nquery after one new contribution to a landmark of n contributions (8 sources): "
          "re-gate + fuse + trust, ms (wall median / best / thread CPU median); cached query us")
    print(f"{'n':>8} {'0% outliers':>22} {'5% outliers':>22} {'cached':>8}")
    for n in sizes:
        cells = []
        for frac in (0.0, 0.05):
            ledger = one_key_ledger(n, frac, seed=n)
            timed_queries(ledger, ("tag", 0), 3, 10**9 - 10)  # caches into use
            med, best, cpu = timed_queries(ledger, ("tag", 0), reps, 10**9)
            cells.append(f"{med * 1e3:.2f} / {best * 1e3:.2f} / {cpu * 1e3:.2f}")
        t0 = time.perf_counter()
        for _ in range(100):
            ledger.belief(("tag", 0))
        cached = (time.perf_counter() - t0) / 100
        print(f"{n:>8} {cells[0]:>22} {cells[1]:>22} {cached * 1e6:>8.1f}")


def touch_one_key(sizes: tuple[int, ...], per_key: int, reps: int) -> None:
    print(f"\ntouch one key: a ledger of n contributions over n/{per_key} landmarks (8 "
          f"sources, 1/8 from a liar +5 m), one new contribution to one landmark, then its "
          f"belief; ms (wall median / best / thread CPU median)")
    first = None
    for n in sizes:
        data = make_stream(n, n // per_key, seed=7)
        _t, ledger = ledger_arrays(data, 100_000)
        timed_queries(ledger, ("tag", 3), 3, 10**9 - 10)
        med, best, cpu = timed_queries(ledger, ("tag", 3), reps, 10**9)
        first = first or (best, cpu)
        print(f"{n:>9,} rows: {med * 1e3:.2f} / {best * 1e3:.2f} / {cpu * 1e3:.2f}  "
              f"({best / first[0]:.2f}x best, {cpu / first[1]:.2f}x CPU the smallest)  "
              f"quarantined {ledger.quarantined_sources()}")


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
    ap.add_argument("--only", default="throughput,query,touch,nees",
                    help="comma-separated sections to run")
    args = ap.parse_args()
    only = set(args.only.split(","))
    n, reps = (20_000, 1) if args.quick else (100_000, 5)
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average {load[0]:.1f} / {load[1]:.1f} / "
          f"{load[2]:.1f} (1 / 5 / 15 min) at start; timings are wall clock unless marked CPU\n")
    if "throughput" in only:
        throughput(n, reps)
    if "query" in only:
        query_after_one_add((1000, 10_000) if args.quick else (1000, 10_000, 100_000), 30)
    if "touch" in only:
        touch_one_key((10_000, 100_000) if args.quick else (10_000, 100_000, 1_000_000), 100,
                      30)
    if "nees" in only:
        nees(200)


if __name__ == "__main__":
    main()
