"""The planned family M30 of HalfCheetah-v4 at thirty seeds (docs/mujoco.md, "HalfCheetah-v4 at thirty seeds"):
raw TD3, raw ALH-a and TD3 with a constant h, 150k steps at the halfcheetah-150k-norm grid's settings, the seeds of
every results folder given pooled (the grid's 1 to 10 and the new 11 to 30). Per run the primary statistic is the
mean evaluation return over the last five evaluations (130k to 150k), which reads less of one evaluation's noise;
the family's three differences get a per-comparison 95% Welch interval, the two-sided permutation p and Holm's
adjusted p over the three. Beside it, not in the family: ours against the authors' ten seeds at 150k (Welch), and
each arm's means at 100k, 150k and over the window; every run's row (its values, wall time, whether it was resumed
and the code revision of each part); where the runs came from; and with `--figure`, the three arms' curves beside
the authors' TD3 and ALH-a. `--power` prints, from the spreads of the seeds given, the smallest difference the
family's test detects at 80% with thirty seeds an arm.

    python -m experiments.mujoco.family_m30 --results experiments/results/sweep_halfcheetah-150k-norm \\
        experiments/results/sweep_halfcheetah-150k-30seeds --figure docs/halfcheetah_30seeds.png
    python -m experiments.mujoco.family_m30 --power --results experiments/results/sweep_halfcheetah-150k-norm
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from scipy import stats

from experiments.mujoco.report import TABLE1_LABELS
from experiments.shared.authors_runs import authors_task, mujoco_runs
from experiments.shared.outputs import write_report
from experiments.shared.provenance import origin, provenance_table, revision
from experiments.shared.runs import read_done, sweep_curves, sweep_runs
from experiments.shared.stats import difference_test, holm_table, values_at, welch_interval
from experiments.shared.sweep_figures import plot_curves

ENV = "HalfCheetah-v4"
WINDOW = (130_000, 150_000)  # the last five evaluations, both ends included
STEPS = (100_000, 150_000)  # descriptions beside the authors'
ARMS = ["td3-plain", "td3-alh-a", "td3-plain-constant-h"]
# (id, arm, against, what differs), in the page's order
FAMILY_M30 = [("M30-a", "td3-alh-a", "td3-plain", "a hypothesis from M, or none"),
              ("M30-b", "td3-alh-a", "td3-plain-constant-h", "a hypothesis from M, or a constant one"),
              ("M30-c", "td3-plain-constant-h", "td3-plain", "a constant h of ALH's width, or none")]
POWER, PLANNED_SEEDS = 0.8, 30


def pooled_curves(folders: list[Path]) -> dict[str, dict[int, tuple]]:
    """{variant: {seed: (steps, returns)}} of the HalfCheetah runs of every folder; a seed of one variant in two
    folders is refused, since pooling it would count it twice."""
    pooled: dict[str, dict[int, tuple]] = {}
    for folder in folders:
        for variant, seeds in sweep_curves(folder).get(ENV, {}).items():
            twice = sorted(set(seeds) & set(pooled.get(variant, {})))
            if twice:
                raise SystemExit(f"family_m30: error: {variant} seed {twice[0]} is in two of the folders given; "
                                 "give each seed's runs once")
            pooled.setdefault(variant, {}).update(seeds)
    return pooled


def window_means(seeds: dict[int, tuple], window=WINDOW) -> np.ndarray:
    """Each seed's mean evaluation return over the evaluations in ``window`` (every seed must have them all)."""
    means = []
    for seed, (steps, returns) in sorted(seeds.items()):
        inside = (steps >= window[0]) & (steps <= window[1])
        if not inside.any():
            raise SystemExit(f"family_m30: error: seed {seed} has no evaluation in {window[0]} to {window[1]}")
        means.append(returns[inside].mean())
    return np.array(means)


def family_table(curves: dict) -> str:
    """Family M30's comparisons whose two arms both have runs, on the window means, with Holm over those made."""
    rows, ps = [], []
    for row, arm, against, what in FAMILY_M30:
        if not (curves.get(arm) and curves.get(against)):
            continue
        x, y = window_means(curves[arm]), window_means(curves[against])
        point, low, high, p = difference_test(x, y)
        ps.append(p)
        rows.append(f"| {row} | {TABLE1_LABELS[arm]} ({len(x)}) | {TABLE1_LABELS[against]} ({len(y)}) | {what} "
                    f"| {point:+.1f} [{low:.1f}, {high:.1f}] ")
    if not rows:
        return "No comparison of family M30 has runs of both its arms yet.\n"
    header = "| # | arm (seeds) | against (seeds) | what differs | difference [95% Welch] | p | Holm |"
    footnote = (f"{len(rows)} of the {len(FAMILY_M30)} comparisons of family M30, planned before the runs: the mean "
                f"over seeds of each run's mean evaluation return from {WINDOW[0] // 1000}k to {WINDOW[1] // 1000}k, "
                "arm minus other, its per-comparison 95% Welch t-interval, the two-sided permutation p (exact up to "
                "2,000,000 splits, a seeded Monte Carlo estimate of as many beyond) and Holm's adjusted p over the "
                "comparisons here (a difference holds over the family where it is below 0.05).")
    return holm_table(header, rows, ps, footnote, p_format=lambda p: f"{p:.3g}")


def welch_p(x: np.ndarray, y: np.ndarray) -> float:
    """The two-sided p of Welch's t-test (unequal variances)."""
    return float(stats.ttest_ind(x, y, equal_var=False).pvalue)


def authors_table(curves: dict, authors: dict | None, step: int = STEPS[-1]) -> str:
    """Ours minus the authors' runs at ``step``, for the arms they ran: a check of the reproduction, no family."""
    theirs = (authors or {}).get(authors_task(ENV, authors), {})
    lines = ["| arm | ours (seeds) | authors' (seeds) | ours minus theirs [95% Welch] | Welch p |",
             "|---|---|---|---|---|"]
    for arm in [a for a in ARMS if curves.get(a) and theirs.get(a)]:
        x, y = values_at(curves[arm], step), values_at(theirs[arm], step)
        point, low, high = welch_interval(x, y)
        lines.append(f"| {TABLE1_LABELS[arm]} | {x.mean():.1f} ({len(x)}) | {y.mean():.1f} ({len(y)}) "
                     f"| {point:+.1f} [{low:.1f}, {high:.1f}] | {welch_p(x, y):.3g} |")
    footnote = (f"Evaluation return at {step // 1000}k; the authors' are HalfCheetah-v3 through mujoco-py, ours "
                "HalfCheetah-v4. Not part of family M30: a check of the reproduction, each p read on its own.")
    return "\n".join([*lines, "", footnote]) + "\n"


def means_table(curves: dict) -> str:
    """Each arm's mean ± std over its seeds at 100k, 150k and over the window: descriptions."""
    lines = ["| arm | seeds | 100k | 150k | window 130k-150k |", "|---|---|---|---|---|"]
    for arm in [a for a in ARMS if curves.get(a)]:
        cells = [values_at(curves[arm], step) for step in STEPS] + [window_means(curves[arm])]
        lines.append(f"| {TABLE1_LABELS[arm]} | {len(cells[0])} | "
                     + " | ".join(f"{x.mean():.1f} ± {x.std(ddof=1):.1f}" for x in cells) + " |")
    return "\n".join([*lines, "", "Mean ± std (ddof = 1) over seeds: descriptions, no test."]) + "\n"


def run_rows(folders: list[Path]) -> dict[tuple[str, int], tuple[float | None, bool, str]]:
    """{(variant, seed): (wall time of the invocation that finished it, whether it was resumed, the code revision
    of each part)} of every HalfCheetah run of the folders."""
    rows = {}
    for folder in folders:
        for run, env, variant, seed in sweep_runs(folder):
            if env == ENV:
                done = read_done(run)
                parts, resumed = origin(done)
                rows[(variant, seed)] = (done.get("wall_s"), resumed, ", ".join(revision(p) for p in parts) or "–")
    return rows


def per_seed_table(curves: dict, rows: dict) -> str:
    """Every run of the three arms: its return at 100k and 150k, its window mean, wall time and revisions."""
    lines = ["| arm | seed | 100k | 150k | window 130k-150k | wall (s) | code revision of each part |",
             "|---|---|---|---|---|---|---|"]
    for arm in [a for a in ARMS if curves.get(a)]:
        for seed, (steps, returns) in sorted(curves[arm].items()):
            at = [f"{returns[steps == step][0]:.1f}" if step in steps else "–" for step in STEPS]
            wall, resumed, revisions = rows.get((arm, seed), (None, False, "–"))
            wall_text = "–" if wall is None else f"{wall:.0f}" + (" (last part; resumed)" if resumed else "")
            window = window_means({seed: (steps, returns)})[0]
            lines.append(f"| {TABLE1_LABELS[arm]} | {seed} | {' | '.join(at)} | {window:.1f} | {wall_text} "
                         f"| {revisions} |")
    footnote = ("Each run's mean evaluation return (eval.csv's `mean`) at 100k and 150k and over the window, and "
                "from its done.json the wall time of the invocation that finished it (of a resumed run, its last part "
                "only) and the code revision of each invocation that trained it.")
    return "\n".join([*lines, "", footnote]) + "\n"


def origins_table(folders: list[Path]) -> str:
    """Where the runs came from: one row per arm, over every folder given."""
    groups: dict[str, list] = {}
    for folder in folders:
        for run, env, variant, _ in sweep_runs(folder):
            if env == ENV and variant in ARMS:
                groups.setdefault(variant, []).append(origin(read_done(run)))
    return provenance_table(["arm"], [([TABLE1_LABELS[a]], groups[a]) for a in ARMS if a in groups])


def detectable_difference(sd_x: float, sd_y: float, n: int, alpha: float, power: float = POWER) -> float:
    """The smallest true difference that a two-sided test at ``alpha`` finds with probability ``power`` when each
    arm has ``n`` seeds of these spreads (normal approximation of Welch's test with t quantiles at 2n - 2 degrees of
    freedom; the permutation test's power at n = 30 is close to the t-test's for near-normal returns)."""
    se = math.sqrt((sd_x**2 + sd_y**2) / n)
    df = 2 * n - 2
    return float((stats.t.ppf(1 - alpha / 2, df) + stats.t.ppf(power, df)) * se)


def power_table(curves: dict, n: int = PLANNED_SEEDS) -> str:
    """For each comparison of M30, the window means' spreads of the seeds given and the smallest difference the test
    detects at 80% with ``n`` seeds an arm, at Holm's first threshold (0.05 / 3) and its last (0.05)."""
    lines = ["| # | arm sd (seeds) | against sd (seeds) | detectable at 0.05 / 3 | detectable at 0.05 |",
             "|---|---|---|---|---|"]
    for row, arm, against, _ in FAMILY_M30:
        if not (curves.get(arm) and curves.get(against)):
            continue
        x, y = window_means(curves[arm]), window_means(curves[against])
        sx, sy = x.std(ddof=1), y.std(ddof=1)
        cells = [detectable_difference(sx, sy, n, a) for a in (0.05 / len(FAMILY_M30), 0.05)]
        lines.append(f"| {row} | {sx:.0f} ({len(x)}) | {sy:.0f} ({len(y)}) | {cells[0]:.0f} | {cells[1]:.0f} |")
    footnote = (f"The smallest difference in the window mean that the family's test detects with probability "
                f"{POWER:.0%} at {n} seeds an arm, if the spreads at {n} seeds are those of the seeds given.")
    return "\n".join([*lines, "", footnote]) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.mujoco.family_m30", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, nargs="+", required=True, help="results folders, pooled")
    parser.add_argument("--power", action="store_true", help="only the power statement, from these folders' spreads")
    parser.add_argument("--out", type=Path, default=None, help="a markdown file to write (default: print)")
    parser.add_argument("--figure", type=Path, default=None, help="a PNG of the three arms' curves beside the authors'")
    opts = parser.parse_args(argv)
    missing = [str(f) for f in opts.results if not f.is_dir()]
    if missing:
        parser.error(f"there is no results folder at {missing[0]}; give sweep results folders")
    curves = pooled_curves(opts.results)
    authors = mujoco_runs()
    tables = [power_table(curves)] if opts.power else [
        family_table(curves), authors_table(curves, authors), means_table(curves),
        per_seed_table(curves, run_rows(opts.results)), origins_table(opts.results)]
    if opts.figure is not None and not opts.power and any(curves.get(a) for a in ARMS):
        plot_curves({ENV: curves}, [a for a in ARMS if curves.get(a)], opts.figure,
                    "HalfCheetah-v4: TD3, ALH-a and TD3 with a constant h", authors=authors)
    text = "\n".join(tables)
    if opts.out is None:
        print(text, end="")
    else:
        write_report(opts.out, text)


if __name__ == "__main__":
    main()
