"""Trust neither sticky nor blind: the probed failures of the old prefix rule, at library
level (bench/liars.py runs the full suite over seeds)."""

from __future__ import annotations

import numpy as np

from droneswarm.fusion import FusionConfig, Ledger

N_LM = 50


def fleet(seed: int, n_obs: int, n_drones: int = 5) -> tuple[np.ndarray, dict[int, tuple]]:
    """Honest drones 1..n (std 0.3-0.6 m, claimed): per drone (lm, seq, means, covs)."""
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-50, 50, (N_LM, 3))
    lm = np.tile(np.arange(N_LM), n_obs)
    out = {}
    for d in range(1, n_drones + 1):
        s = rng.uniform(0.3, 0.6)
        means = truth[lm] + rng.normal(size=(lm.size, 3)) * s
        out[d] = (lm, np.arange(lm.size), means, np.tile(np.eye(3) * s * s, (lm.size, 1, 1)))
    return truth, out


def ledger_of(drones: dict[int, tuple], config: FusionConfig | None = None) -> Ledger:
    led = Ledger(config)
    for d, (lm, seq, means, covs) in sorted(drones.items()):
        led.add_arrays(d, seq, seq * 1000, [("tag", int(k)) for k in lm], means, covs)
    return led


def rmse(led: Ledger, truth: np.ndarray) -> float:
    b = led.beliefs()
    err = np.array([b[("tag", k)].mean - truth[k] for k in range(N_LM)])
    return float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))


def test_a_subtle_confident_liar_is_found_across_landmarks() -> None:
    """0.5 m bias claimed at 0.05 m, 2 observations per landmark: each row passes the gate;
    its consistency with the other sources, summed over landmarks, does not."""
    truth, drones = fleet(1, 2)
    lm, seq, _m, _c = drones[5]
    rng = np.random.default_rng(2)
    drones[5] = (lm, seq, truth[lm] + [0.5, 0.0, 0.0] + rng.normal(size=(lm.size, 3)) * 0.05,
                 np.tile(np.eye(3) * 0.05 ** 2, (lm.size, 1, 1)))
    led = ledger_of(drones)
    t = led.trust()[5]
    assert t.faulty and t.log10_p[1] < -4  # consistency alone would flag it
    assert t.consistency_dof >= 3 * 30 and t.consistency_d2 > 2 * t.consistency_dof
    assert not any(led.trust()[d].faulty for d in range(1, 5))
    honest = ledger_of({d: v for d, v in drones.items() if d != 5})
    assert rmse(led, truth) <= 1.05 * rmse(honest, truth)
    # Every decision carries its numbers.
    assert f"over {t.consistency_dof} dof on" in t.evidence and "log10 p=" in t.evidence


def test_an_early_burst_clears_as_good_data_arrives() -> None:
    """5 bad detections among an honest drone's first 10: quarantined while they are most
    of its history, cleared by the rest of the flight (the old rule kept it for good)."""
    truth, drones = fleet(3, 10)
    lm, seq, means, covs = drones[2]
    means = means.copy()
    means[[0, 2, 4, 6, 8], 0] += 50.0
    early = {d: (v[0][:10], v[1][:10], v[2][:10], v[3][:10]) for d, v in drones.items()}
    early[2] = (lm[:10], seq[:10], means[:10], covs[:10])
    first = ledger_of(early, FusionConfig(trust_min_gated=5))
    assert first.trust()[2].faulty and first.trust()[2].reason == "rejections"
    drones[2] = (lm, seq, means, covs)
    led = ledger_of(drones)
    t = led.trust()[2]
    assert not t.faulty and t.rejected >= 5 and t.accepted >= 490
    assert led.quarantined_sources() == []


def test_two_colluding_confident_liars_are_both_quarantined() -> None:
    truth, drones = fleet(4, 10)
    rng = np.random.default_rng(5)
    for d in (4, 5):
        lm, seq, _m, _c = drones[d]
        drones[d] = (lm, seq, truth[lm] + [0.0, 2.0, 0.0] + rng.normal(size=(lm.size, 3)) * 0.1,
                     np.tile(np.eye(3) * 0.01, (lm.size, 1, 1)))
    led = ledger_of(drones)
    assert led.quarantined_sources() == [4, 5]
    assert all(led.trust()[d].reason == "minority" for d in (4, 5))
    honest = ledger_of({d: v for d, v in drones.items() if d < 4})
    assert rmse(led, truth) <= 1.05 * rmse(honest, truth)
    # The disagreement stays visible: each landmark reports the colluders' cluster.
    b = led.belief(("tag", 0))
    assert b.in_conflict and b.conflict is not None
    assert b.conflict.clusters[1].sources == (4, 5)


def test_a_majority_of_colluders_is_reported_as_a_conflict_not_hidden() -> None:
    truth, drones = fleet(6, 2)
    rng = np.random.default_rng(7)
    for d in (3, 4, 5):
        lm, seq, _m, _c = drones[d]
        drones[d] = (lm, seq, truth[lm] + [2.0, 0.0, 0.0] + rng.normal(size=(lm.size, 3)) * 0.1,
                     np.tile(np.eye(3) * 0.01, (lm.size, 1, 1)))
    led = ledger_of(drones)
    conflicts = [b for b in led.beliefs().values() if b.in_conflict]
    assert len(conflicts) >= N_LM // 2
    assert all({1, 2} <= set(b.conflict.clusters[1].sources) for b in conflicts
               if b.conflict is not None)


def test_trust_is_a_function_of_the_whole_set_not_of_arrival() -> None:
    truth, drones = fleet(8, 2)
    lm, seq, means, covs = drones[3]
    means = means.copy()
    means[:, 2] += 3.0  # a gross liar
    drones[3] = (lm, seq, means, np.tile(np.eye(3) * 0.01, (lm.size, 1, 1)))
    a = ledger_of(drones)
    b = Ledger()
    rng = np.random.default_rng(0)
    rows = [(d, i) for d, v in drones.items() for i in range(v[0].size)]
    for j in rng.permutation(len(rows)).tolist():
        d, i = rows[j]
        lm_, seq_, m_, c_ = drones[d]
        b.add_arrays(d, seq_[i: i + 1], seq_[i: i + 1] * 1000, [("tag", int(lm_[i]))],
                     m_[i: i + 1], c_[i: i + 1])
        if j % 37 == 0:
            b.trust()
    assert a.trust() == b.trust() and a.beliefs() == b.beliefs()
    assert a.quarantined_sources() == [3]


def test_every_quarantine_carries_the_numbers_that_decided_it() -> None:
    """A quarantined source is reported with the tests of the level that quarantined it:
    its worst p is below trust_alpha and its evidence text quotes that p (reported at the
    last level, without it, its numbers could read p = 1 beside 'quarantined')."""
    import math

    limit = math.log10(FusionConfig().trust_alpha)
    n_flagged = 0
    for seed in range(6):
        truth, drones = fleet(seed, 2 + 8 * (seed % 2))
        rng = np.random.default_rng(seed + 50)
        for liar, bias_m in ((5, 2.0), (4, 1.0)):  # two colluders of different bias
            lm, seq, _m, _c = drones[liar]
            drones[liar] = (lm, seq, truth[lm] + [bias_m, 0.0, 0.0]
                            + rng.normal(size=(lm.size, 3)) * 0.1,
                            np.tile(np.eye(3) * 0.01, (lm.size, 1, 1)))
        for d, t in ledger_of(drones).trust().items():
            if not t.faulty:
                continue
            n_flagged += 1
            worst = min(t.log10_p)
            assert worst < limit, (seed, d, t.evidence)
            assert t.evidence.startswith("quarantined: the ")
            assert f"log10 p={worst:.1f} <" in t.evidence
    assert n_flagged >= 6
