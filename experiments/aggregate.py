"""Tables and learning curves from a sweep's results folder (reads nothing else).

    python experiments/aggregate.py --results experiments/results/sweep_small [--out DIR]

Writes into --out (default: <results>/aggregate): results.md and curves_<agent>.png (the paper's
Figures 8 and 10), ablations_<env>.png (Figure 9) when the sweep has ablations.

* Table 1 (the paper's definition): per task and variant, the best point of the seed-averaged
  evaluation curve, +- the standard deviation across seeds (ddof = 0) at that point; the
  normalised score is 100 x min-max across the listed variants per task, and its average.
* What the paper lacks (rliable's method): per variant, the interquartile mean (IQM) of the final
  normalised scores of all runs, with a 95% stratified (per task) percentile-bootstrap interval;
  and the probability that an ALH variant improves on the plain agent, P(X > Y) averaged over
  tasks, with its interval. A run's final score is its last evaluation, min-max normalised per
  task across the variants' seed-averaged final returns.
* Table 2: each ablation's Max (best point) and Average (mean over the curve) aggregates, in
  percent of the full method, when the sweep has ablations.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

FOLDER = re.compile(r"^(?P<env>[^_]+(?:_[^_]+)*?)__(?P<variant>[\w-]+)__seed(?P<seed>\d+)$")
ABLATIONS = ("no-detach", "no-localization", "no-adaptation")
BOOTSTRAP_RESAMPLES = 2000


def load(results: Path) -> dict[str, dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]]:
    """{env: {variant: {seed: (steps, mean returns)}}} of every finished run."""
    runs: dict = defaultdict(lambda: defaultdict(dict))
    for folder in sorted(results.iterdir()):
        match = FOLDER.match(folder.name)
        if not match or not (folder / "done.json").is_file() or not (folder / "eval.csv").is_file():
            continue
        with open(folder / "eval.csv") as f:
            rows = list(csv.DictReader(f))
        steps = np.array([int(r["step"]) for r in rows])
        returns = np.array([float(r["mean"]) for r in rows])
        runs[match["env"]][match["variant"]][int(match["seed"])] = (steps, returns)
    if not runs:
        raise SystemExit(f"aggregate.py: error: no finished runs in {results}; run experiments/sweep.py first")
    return runs


def curve_matrix(seeds: dict[int, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(steps common to every seed, returns of shape (seeds, steps))."""
    common = sorted(set.intersection(*[set(s.tolist()) for s, _ in seeds.values()]))
    matrix = np.stack([r[np.isin(s, common)] for s, r in seeds.values()])
    return np.array(common), matrix


def table1(runs) -> dict:
    """{env: {variant: (best of the seed mean, std across seeds there, normalised score)}}."""
    out = {}
    for env, variants in runs.items():
        best = {}
        for variant, seeds in variants.items():
            _, matrix = curve_matrix(seeds)
            mean = matrix.mean(axis=0)
            i = int(np.argmax(mean))
            best[variant] = (mean[i], matrix[:, i].std())
        lo, hi = min(b for b, _ in best.values()), max(b for b, _ in best.values())
        out[env] = {v: (b, sd, 100.0 * (b - lo) / (hi - lo) if hi > lo else 100.0) for v, (b, sd) in best.items()}
    return out


def final_scores(runs) -> dict[str, dict[str, np.ndarray]]:
    """{variant: {env: normalised final score of each seed}}, min-max per task across variants."""
    finals = {env: {v: curve_matrix(seeds)[1][:, -1] for v, seeds in variants.items()}
              for env, variants in runs.items()}
    scores: dict = defaultdict(dict)
    for env, per_variant in finals.items():
        means = [x.mean() for x in per_variant.values()]
        lo, hi = min(means), max(means)
        for variant, x in per_variant.items():
            scores[variant][env] = 100.0 * (x - lo) / (hi - lo) if hi > lo else np.full_like(x, 100.0)
    return scores


def iqm(x: np.ndarray) -> float:
    return float(stats.trim_mean(x, 0.25))


def iqm_with_ci(per_env: dict[str, np.ndarray]) -> tuple[float, float, float]:
    samples = tuple(per_env.values())  # one sample per task: scipy resamples each on its own (stratified)
    point = iqm(np.concatenate(samples))
    ci = stats.bootstrap(samples, lambda *s: iqm(np.concatenate(s)), n_resamples=BOOTSTRAP_RESAMPLES,
                         method="percentile", vectorized=False, random_state=np.random.default_rng(0))
    return point, float(ci.confidence_interval.low), float(ci.confidence_interval.high)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) over all pairs of runs, ties counting one half (the Mann-Whitney U statistic / n m)."""
    diff = x[:, None] - y[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def improvement_with_ci(x_per_env: dict, y_per_env: dict) -> tuple[float, float, float]:
    envs = sorted(set(x_per_env) & set(y_per_env))
    samples = tuple(a for env in envs for a in (x_per_env[env], y_per_env[env]))

    def statistic(*s):
        return float(np.mean([probability_of_improvement(s[2 * i], s[2 * i + 1]) for i in range(len(envs))]))

    point = statistic(*samples)
    ci = stats.bootstrap(samples, statistic, n_resamples=BOOTSTRAP_RESAMPLES, method="percentile",
                         vectorized=False, random_state=np.random.default_rng(0))
    return point, float(ci.confidence_interval.low), float(ci.confidence_interval.high)


def table2(runs, env: str, agent: str) -> list[tuple[str, str, dict[str, float]]]:
    """[(aggregate, setting, {'ALH-g': percent, 'ALH-a': percent})] for one env and agent."""
    variants = runs[env]
    rows = []
    for aggregate in ("Max", "Average"):
        for setting in ("our", *ABLATIONS):
            cells = {}
            for base in ("alh-g", "alh-a"):
                full, ablated = f"{agent}-{base}", f"{agent}-{base}" + ("" if setting == "our" else f"-{setting}")
                if full in variants and ablated in variants:
                    f_mean, a_mean = (curve_matrix(variants[v])[1].mean(axis=0) for v in (full, ablated))
                    pick = np.max if aggregate == "Max" else np.mean
                    cells[base.upper().replace("ALH-", "ALH-")] = 100.0 * pick(a_mean) / pick(f_mean)
            if cells:
                rows.append((aggregate, setting, cells))
    return rows


def plot_curves(runs, variants: list[str], path: Path, title: str) -> None:
    envs = [e for e in runs if any(v in runs[e] for v in variants)]
    cols = min(4, len(envs))
    rows = -(-len(envs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.5 * cols, 3.3 * rows), squeeze=False)
    for ax, env in zip(axes.flat, envs, strict=False):  # the grid may have spare axes
        for variant in variants:
            if variant in runs[env]:
                steps, matrix = curve_matrix(runs[env][variant])
                mean, std = matrix.mean(axis=0), matrix.std(axis=0)
                (line,) = ax.plot(steps, mean, label=f"{variant} ({len(matrix)})")
                ax.fill_between(steps, mean - std / 2, mean + std / 2, color=line.get_color(), alpha=0.2)
        ax.set_title(env)
        ax.set_xlabel("training step")
        ax.set_ylabel("evaluation return")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(envs):]:
        ax.axis("off")
    fig.suptitle(f"{title} (band: half a std over seeds; legend: number of seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(runs, out: Path) -> str:
    t1 = table1(runs)
    variants = sorted({v for per in runs.values() for v in per})
    lines = ["## Table 1: best seed-averaged evaluation return", "",
             "| task | " + " | ".join(variants) + " |", "|---|" + "---|" * len(variants)]
    for env, per in t1.items():
        cells = [f"{per[v][0]:.2f} ± {per[v][1]:.2f}" if v in per else "-" for v in variants]
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    complete = [v for v in variants if all(v in per for per in t1.values())]
    averages = {v: np.mean([t1[env][v][2] for env in t1]) for v in complete}
    lines.append("| Avg (normalised) | " + " | ".join(f"{averages[v]:.2f}" if v in averages else "-"
                                                       for v in variants) + " |")
    lines += ["", "## Final normalised scores: IQM with 95% stratified bootstrap CI", "",
              "| variant | runs | IQM | 95% CI |", "|---|---|---|---|"]
    scores = final_scores(runs)
    for v in variants:
        point, lo, hi = iqm_with_ci(scores[v])
        n = sum(len(x) for x in scores[v].values())
        point, lo, hi = (round(x, 1) + 0.0 for x in (point, lo, hi))  # + 0.0: no "-0.0" in the table
        lines.append(f"| {v} | {n} | {point:.1f} | [{lo:.1f}, {hi:.1f}] |")
    pairs = [(f"{a}-{m}", f"{a}-plain") for a in ("td3", "ddpg") for m in ("alh-g", "alh-a")
             if f"{a}-{m}" in scores and f"{a}-plain" in scores]
    if pairs:
        lines += ["", "## Probability of improvement over the plain agent (final scores)", "",
                  "| comparison | P(X > Y) | 95% CI |", "|---|---|---|"]
        for x, y in pairs:
            point, lo, hi = improvement_with_ci(scores[x], scores[y])
            lines.append(f"| {x} > {y} | {point:.2f} | [{lo:.2f}, {hi:.2f}] |")
    for env in runs:
        for agent in ("td3", "ddpg"):
            rows = table2(runs, env, agent)
            if any(setting != "our" for _, setting, _ in rows):
                lines += ["", f"## Table 2: ablations of {agent} on {env} (percent of the full method)", "",
                          "| aggregate | setting | ALH-g | ALH-a |", "|---|---|---|---|"]
                for aggregate, setting, cells in rows:
                    lines.append(f"| {aggregate} | {setting} | " + " | ".join(
                        f"{cells[k]:.2f}%" if k in cells else "-" for k in ("ALH-G", "ALH-A")) + " |")
                plot_curves({env: runs[env]}, [v for v in runs[env] if v.startswith(f"{agent}-alh")],
                            out / f"ablations_{agent}_{env}.png", f"{agent} ablations on {env}")
    for agent in ("td3", "ddpg"):
        main_variants = [f"{agent}-{m}" for m in ("plain", "alh-g", "alh-a") if f"{agent}-{m}" in variants]
        if main_variants:
            plot_curves(runs, main_variants, out / f"curves_{agent}.png", f"{agent.upper()}: plain, ALH-g and ALH-a")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="default: <results>/aggregate")
    opts = parser.parse_args(argv)
    out = opts.out or opts.results / "aggregate"
    out.mkdir(parents=True, exist_ok=True)
    text = report(load(opts.results), out)
    (out / "results.md").write_text(text)
    print(text)
    print(f"written to {out}")


if __name__ == "__main__":
    sys.exit(main())
