"""Every statistic the reports print: the paper's curve aggregates (best point of the seed-averaged curve, percent
of the full method), rliable's interquartile mean and probability of improvement with stratified bootstrap
intervals, differences of means with Welch t-intervals and exact permutation tests, t-intervals of a mean, and
for the case study's arrival counts the Wilson interval and Fisher's exact tests.

``seeds`` below is {seed: (evaluation steps, values)}, one variant on one task as runs.sweep_curves gives it.
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
from scipy import stats

BOOTSTRAP_RESAMPLES = 2000


def curve_matrix(seeds: dict[int, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(steps common to every seed, values of shape (seeds, steps))."""
    common = sorted(set.intersection(*[set(s.tolist()) for s, _ in seeds.values()]))
    matrix = np.stack([r[np.isin(s, common)] for s, r in seeds.values()])
    return np.array(common), matrix


def best_point(seeds) -> tuple[float, float]:
    """The paper's "best policy": the best point of the seed-averaged curve, and the std across seeds there."""
    _, matrix = curve_matrix(seeds)
    mean = matrix.mean(axis=0)
    i = int(np.argmax(mean))
    return float(mean[i]), float(matrix[:, i].std())


def values_at(seeds, step: int) -> np.ndarray:
    """Each seed's value at one evaluation step (every seed must have it)."""
    return np.array([r[s == step][0] for s, r in seeds.values()])


def mean_curve(groups: list) -> np.ndarray:
    """The seed-averaged curve of each group of seeds, averaged over the groups (datasets) on their common
    steps; a single group gives its seed-averaged curve."""
    common = sorted(set.intersection(*[set(s.tolist()) for seeds in groups for s, _ in seeds.values()]))
    return np.mean([curve_matrix({k: (s, r[np.isin(s, common)]) for k, (s, r) in seeds.items()})[1].mean(axis=0)
                    for seeds in groups], axis=0)


def percent_of_full(full, ablated, aggregate: str) -> float:
    """The paper's ablation aggregates: the ablation's best point ("Max") or mean over the curve ("Average") of
    its seed-averaged curve, in percent of the full method's. ``full`` and ``ablated`` are the seeds of one
    task, or lists of them (one per dataset), whose curves are then averaged over the datasets first, as the
    paper's Table 4 does (its Average row comes out of the authors' runs only so)."""
    pick = np.max if aggregate == "Max" else np.mean
    f_mean, a_mean = (mean_curve(x if isinstance(x, list) else [x]) for x in (full, ablated))
    return float(100.0 * pick(a_mean) / pick(f_mean))


def final_values(runs) -> dict[str, dict[str, np.ndarray]]:
    """{env: {variant: each seed's value at the last evaluation common to the variant's seeds}}."""
    return {env: {v: curve_matrix(seeds)[1][:, -1] for v, seeds in variants.items()} for env, variants in runs.items()}


def mean_interval(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column of (seeds, steps): the mean and its 95% t-interval over the seeds."""
    mean = matrix.mean(axis=0)
    half = stats.t.ppf(0.975, len(matrix) - 1) * matrix.std(axis=0, ddof=1) / math.sqrt(len(matrix))
    return mean, mean - half, mean + half


def iqm(x: np.ndarray) -> float:
    """The interquartile mean: the mean of the middle half of ``x``."""
    return float(stats.trim_mean(x, 0.25))


def bootstrap_ci(samples: tuple, statistic) -> tuple[float, float]:
    """95% percentile interval, each sample (task) resampled on its own; nan where a sample has a single run,
    which scipy cannot resample."""
    if min(len(x) for x in samples) < 2:
        return math.nan, math.nan
    ci = stats.bootstrap(samples, statistic, n_resamples=BOOTSTRAP_RESAMPLES, method="percentile",
                         vectorized=False, random_state=np.random.default_rng(0))
    return float(ci.confidence_interval.low), float(ci.confidence_interval.high)


def iqm_with_ci(per_env: dict[str, np.ndarray]) -> tuple[float, float, float]:
    """(IQM of all runs of all tasks, its 95% bootstrap interval stratified by task)."""
    samples = tuple(per_env.values())  # one sample per task: scipy resamples each on its own (stratified)
    point = iqm(np.concatenate(samples))
    return point, *bootstrap_ci(samples, lambda *s: iqm(np.concatenate(s)))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) over all pairs of runs, ties counting one half (the Mann-Whitney U statistic / n m)."""
    diff = x[:, None] - y[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def improvement_with_ci(x_per_env: dict, y_per_env: dict) -> tuple[float, float, float]:
    """(P(X > Y) averaged over the tasks both ran on, its 95% bootstrap interval stratified by task)."""
    envs = sorted(set(x_per_env) & set(y_per_env))
    samples = tuple(a for env in envs for a in (x_per_env[env], y_per_env[env]))

    def statistic(*s):
        return float(np.mean([probability_of_improvement(s[2 * i], s[2 * i + 1]) for i in range(len(envs))]))

    return statistic(*samples), *bootstrap_ci(samples, statistic)


def welch_interval(x: np.ndarray, y: np.ndarray, confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean(x) - mean(y), its Welch t-interval): the difference's standard error from each group's own sample
    variance, with the Welch-Satterthwaite degrees of freedom. Unlike a percentile bootstrap, which resamples five
    seeds as if they were the population and comes out too narrow at that size, its coverage at 5 and 10 seeds per
    group is close to nominal for near-normal returns; it is approximate for skewed ones, which the permutation
    test beside it does not need to assume."""
    point = float(x.mean() - y.mean())
    vx, vy = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    se = math.sqrt(vx + vy)
    if se == 0:
        return point, point, point
    df = (vx + vy) ** 2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
    half = stats.t.ppf(0.5 + confidence / 2, df) * se
    return point, point - half, point + half


PERMUTATION_LIMIT = 2_000_000  # splits enumerated exactly; beyond, a Monte Carlo estimate of as many


@functools.lru_cache(maxsize=4)
def all_splits(n: int, k: int) -> np.ndarray:
    """Every way to choose k of n runs as one group, as a read-only boolean (comb(n, k), n) matrix. Cached: a page's
    family tests the same group sizes many times, and enumerating the 184756 splits of 10 against 10 seeds takes
    longer than the test itself."""
    members = np.zeros((math.comb(n, k), n), dtype=bool)
    for row, chosen in enumerate(itertools.combinations(range(n), k)):
        members[row, list(chosen)] = True
    members.flags.writeable = False
    return members


def permutation_p(x: np.ndarray, y: np.ndarray) -> float:
    """The two-sided p of the exact permutation test of a difference in means: the fraction of all ways to split the
    pooled runs into groups of len(x) and len(y) whose |difference of means| is at least the observed one. Exact at
    any number of seeds under the null that the two variants' runs are exchangeable (no normality needed); with 5
    and 5 seeds there are 252 splits, so the smallest p is 2/252 = 0.008."""
    pooled = np.concatenate([x, y]).astype(float)
    n, k = len(pooled), len(x)
    observed = abs(x.mean() - y.mean())
    if math.comb(n, k) <= PERMUTATION_LIMIT:
        members = all_splits(n, k)
    else:
        rng = np.random.default_rng(0)
        members = np.argsort(rng.random((PERMUTATION_LIMIT, n)), axis=1) < k
    sums = members @ pooled
    diffs = np.abs(sums / k - (pooled.sum() - sums) / (n - k))
    return float(np.mean(diffs >= observed - 1e-9 * max(1.0, observed)))


def difference_test(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    """(mean(x) - mean(y), its 95% Welch t-interval, the exact two-sided permutation p)."""
    return (*welch_interval(x, y), permutation_p(x, y))


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval (without continuity correction) of a binomial proportion successes / n.

    Chosen over the normal (Wald) interval because with 10 seeds the counts 0 and n are likely,
    where Wald collapses to a zero-width interval; Wilson stays inside [0, 1] and is informative."""
    ci = stats.binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    return ci.low, ci.high


def contingency_table(successes: int, n: int, other_successes: int, other_n: int) -> list[list[int]]:
    """Rows: the two groups; columns: seeds that arrived, seeds that did not (scipy rejects negative counts)."""
    return [[successes, n - successes], [other_successes, other_n - other_successes]]


def fisher_one_sided(successes: int, n: int, base_successes: int, base_n: int) -> float:
    """One-sided Fisher exact test that group A (successes of n) arrives more often than the baseline
    (base_successes of base_n): the probability that A gets at least ``successes`` of the pooled arrivals."""
    return stats.fisher_exact(contingency_table(successes, n, base_successes, base_n), alternative="greater").pvalue


def fisher_two_sided(successes: int, n: int, other_successes: int, other_n: int) -> float:
    """Two-sided Fisher exact test that two groups arrive at different rates: the probability of every split
    of the pooled arrivals that is no more likely than the observed one."""
    return stats.fisher_exact(contingency_table(successes, n, other_successes, other_n)).pvalue


def holm_adjusted(pvalues: list[float]) -> list[float]:
    """Holm's step-down adjusted p of a family of N comparisons, in the input order: with the p sorted ascending,
    the i-th smallest (1-based) becomes max over j <= i of min(1, (N - j + 1) p_(j)). A comparison holds over the
    family, at family-wise error 0.05 whatever the dependence between the tests, where its adjusted p is below 0.05;
    it rejects at least what Bonferroni (N p) rejects. Ties keep their input order; a family of one is unchanged."""
    n = len(pvalues)
    adjusted = [0.0] * n
    running = 0.0
    for rank, index in enumerate(sorted(range(n), key=lambda i: pvalues[i])):
        running = max(running, min(1.0, (n - rank) * pvalues[index]))
        adjusted[index] = running
    return adjusted


def p_text(p: float) -> str:
    """A p as the pages print it: two significant digits below 0.001, else three decimals."""
    return f"{p:.2g}" if p < 0.001 else f"{p:.3f}"


def holm_table(header: str, rows: list[str], ps: list[float], footnote: str, p_format=p_text) -> str:
    """A family of comparisons as a markdown table: ``header`` (whose last two columns are p and Holm), one row
    per comparison (its cells up to its p), each with its p of ``ps`` and its Holm-adjusted p over the family
    (holm_adjusted), then ``footnote``."""
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    lines += [f"{row}| {p_format(p)} | {p_format(h)} |" for row, p, h in zip(rows, ps, holm_adjusted(ps), strict=True)]
    return "\n".join([*lines, "", footnote]) + "\n"
