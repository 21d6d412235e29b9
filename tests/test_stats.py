"""The statistics behind every "A minus B" of the reports, against scipy's own implementations and hand counts."""

import itertools
import math

import numpy as np
import pytest
from scipy import stats as scipy_stats

from experiments.shared import stats


def test_welch_interval_is_scipys_welch_t_interval():
    rng = np.random.default_rng(3)
    for n, m in ((5, 5), (10, 10), (5, 10)):
        x, y = rng.normal(100, 50, n), rng.lognormal(4, 1, m)
        point, low, high = stats.welch_interval(x, y)
        ci = scipy_stats.ttest_ind(x, y, equal_var=False).confidence_interval(0.95)
        assert point == pytest.approx(x.mean() - y.mean(), abs=1e-12)
        assert (low, high) == (pytest.approx(ci.low, rel=1e-12), pytest.approx(ci.high, rel=1e-12))
    # by hand: x = 1, 2, 3 and y = 4, 6, 8: se^2 = 1/3 + 4/3, df = (5/3)^2 / ((1/3)^2 / 2 + (4/3)^2 / 2) = 50/17
    point, low, high = stats.welch_interval(np.array([1.0, 2, 3]), np.array([4.0, 6, 8]))
    half = scipy_stats.t.ppf(0.975, 50 / 17) * math.sqrt(5 / 3)
    assert (point, low, high) == (-4.0, pytest.approx(-4 - half, rel=1e-12), pytest.approx(-4 + half, rel=1e-12))


def test_permutation_p_counts_every_split():
    # 1, 2, 3 against 4, 5, 6: of the 20 splits, only the observed one and its mirror are as extreme
    assert stats.permutation_p(np.array([1.0, 2, 3]), np.array([4.0, 5, 6])) == 2 / 20
    assert stats.permutation_p(np.array([1.0, 2, 3]), np.array([1.0, 2, 3])) == 1.0
    # 5 against 5 seeds: 252 splits, so the smallest p is 2/252
    assert stats.permutation_p(np.arange(5.0), np.arange(5.0) + 100) == pytest.approx(2 / 252)
    rng = np.random.default_rng(0)
    # equal groups: the null distribution is symmetric, and scipy's two-sided p (twice the smaller tail) is ours
    x, y = rng.normal(0, 1, 5), rng.normal(1, 2, 5)
    exact = scipy_stats.permutation_test((x, y), lambda a, b: np.mean(a) - np.mean(b), n_resamples=np.inf,
                                         permutation_type="independent", alternative="two-sided")
    assert stats.permutation_p(x, y) == pytest.approx(exact.pvalue, abs=1e-12)
    # unequal groups: ours is P(|difference| >= observed), counted here split by split
    x, y = rng.normal(0, 1, 4), rng.normal(1, 2, 7)
    pooled = np.concatenate([x, y])
    splits = [np.isin(np.arange(11), chosen) for chosen in itertools.combinations(range(11), 4)]
    extreme = [abs(pooled[s].mean() - pooled[~s].mean()) >= abs(x.mean() - y.mean()) - 1e-12 for s in splits]
    assert len(splits) == 330 and stats.permutation_p(x, y) == pytest.approx(np.mean(extreme), abs=1e-12)


def test_past_the_limit_the_permutation_p_is_a_close_monte_carlo_estimate(monkeypatch):
    rng = np.random.default_rng(1)
    x, y = rng.normal(0, 1, 8), rng.normal(0.8, 1, 8)
    exact = stats.permutation_p(x, y)  # C(16, 8) = 12870 splits, enumerated
    monkeypatch.setattr(stats, "PERMUTATION_LIMIT", 5000)
    estimate = stats.permutation_p(x, y)
    assert estimate != exact and abs(estimate - exact) < 0.02


def test_difference_test_of_the_hopper_runs_the_issue_recomputed():
    """ALH-a minus TD3 on Hopper-v4 at 200k, the five committed seeds of each (docs/mujoco.md): Welch [-532, 2750]."""
    alh_a = np.array([3307.9, 1341.1, 3147.7, 793.4, 453.9])
    td3 = np.array([675.8, 830.2, 668.9, 1032.7, 291.5])
    point, low, high, p = stats.difference_test(alh_a, td3)
    assert round(point) == 1109 and (round(low), round(high)) == (-532, 2750)
    assert p == pytest.approx(30 / 252, abs=1e-12)  # 30 of the 252 splits as extreme


def test_holm_adjusted_steps_down_in_the_input_order():
    # sorted: 0.01 (x3 = 0.03), 0.03 (x2 = 0.06), 0.04 (x1 = 0.04, raised to the running max 0.06)
    assert stats.holm_adjusted([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06], abs=1e-15)
    assert stats.holm_adjusted([0.2]) == [0.2]
    assert stats.holm_adjusted([]) == []
    # capped at 1: 2 x 0.6 and 0.9 (raised to 1)
    assert stats.holm_adjusted([0.9, 0.6]) == [1.0, 1.0]
    # 4 x 0.01 = 0.04, 3 x 0.02 = 0.06, 2 x 0.02 = 0.04 -> 0.06, 1 x 0.5
    assert stats.holm_adjusted([0.5, 0.02, 0.01, 0.02]) == pytest.approx([0.5, 0.06, 0.04, 0.06], abs=1e-15)
    # never below Bonferroni's nor above it: Holm's adjusted p lies between p and N p
    rng = np.random.default_rng(1)
    p = list(rng.random(12) ** 3)
    adjusted = stats.holm_adjusted(p)
    assert all(a >= q and a <= min(1.0, 12 * q) + 1e-15 for a, q in zip(adjusted, p, strict=True))
