"""Tables and learning curves from a sweep's results folder (reads nothing else).

    python experiments/aggregate.py --results experiments/results/sweep_small [--out DIR]
    python experiments/aggregate.py --authors [--out docs/authors_tables.md]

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

An offline results folder (sweep.py --preset offline-*: folders <dataset>__<method>__seed<k> of the
offline methods, or eval.csv files with D4RL-normalised `score_mean`) gets the paper's Appendix C
instead, on the normalised scores (raw returns, said in every heading, when a run lacks them):
* Table 3: per dataset and method, the best point of the seed-averaged score curve +- the std
  across seeds there; then per-environment and overall averages of these best scores, and the
  paper's published averages as a reference row (theirs: D4RL -v2, not ours).
* Table 4, when the grid has ablations: each ablation's Max and Average aggregates in percent of
  the full ALH+BC, per dataset and averaged over datasets.
* The IQM of the final scores (the last evaluation of each run, already normalised, so no min-max)
  with a 95% bootstrap interval stratified by dataset, and P(X > TD3+BC) per method.
* offline_curves.png (Figure 11) and offline_ablations.png (Figure 12): score vs gradient step.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import EngFormatter  # noqa: E402
from scipy import stats  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments.authors_runs import PAPER_STEPS, SOURCE, mujoco_runs, offline_runs, task  # noqa: E402
from experiments.sweep import (  # noqa: E402  (one list of offline methods and datasets, the sweep's)
    D4RL_QUALITIES,
    OFFLINE_ABLATIONS,
    OFFLINE_MAIN_METHODS,
    OFFLINE_METHODS,
    dataset_env,
)

FOLDER = re.compile(r"^(?P<env>[^_]+(?:_[^_]+)*?)__(?P<variant>[\w-]+)__seed(?P<seed>\d+)$")
ABLATIONS = ("no-detach", "no-localization", "no-adaptation")
BOOTSTRAP_RESAMPLES = 2000
DPI = 110
FIGURE_WIDTH = 8.0  # inches: 880 pixels at DPI, which every figure is drawn for
AGENTS = ("td3", "ddpg", "sac")
SCORE, RETURN = "score_mean", "mean"  # eval.csv columns: D4RL-normalised score (offline only), raw return
LABELS = {"alh-bc": "ALH+BC", "alh": "ALH", "td3-bc": "TD3+BC", "bc": "BC",
          **{f"alh-bc-{a}": f"ALH+BC, {a.replace('-', ' ')}" for a in ABLATIONS},
          **{f"alh-{a}": f"ALH, {a.replace('-', ' ')}" for a in ABLATIONS}}
# The paper's Table 3, "Avg All" row (15 D4RL -v2 datasets, 1M steps): a published reference point, not ours.
PAPER_TABLE3_AVERAGES = {"alh-bc": 74.6, "alh": 25.8, "td3-bc": 76.8, "bc": 64.1}


def finished_runs(results: Path) -> list[tuple[Path, re.Match]]:
    """(folder, name match) of every run that finished and has its eval.csv at its top."""
    found = []
    for folder in sorted(results.iterdir()):
        match = FOLDER.match(folder.name)
        if match and (folder / "done.json").is_file() and (folder / "eval.csv").is_file():
            found.append((folder, match))
    if not found:
        raise SystemExit(f"aggregate.py: error: no finished runs in {results}; run experiments/sweep.py first")
    return found


def value_column(results: Path) -> str:
    """score_mean when every finished run has normalised scores, else mean: one table never mixes the two."""
    def header(folder: Path) -> list[str]:
        with open(folder / "eval.csv") as f:
            return f.readline().strip().split(",")

    return SCORE if all(SCORE in header(folder) for folder, _ in finished_runs(results)) else RETURN


def load(results: Path, column: str | None = None) -> dict[str, dict[str, dict[int, tuple[np.ndarray, np.ndarray]]]]:
    """{env or dataset: {variant: {seed: (steps, values)}}} of every finished run; values are eval.csv's
    ``column`` (default: value_column's choice, i.e. mean returns for online runs)."""
    column = column or value_column(results)
    runs: dict = defaultdict(lambda: defaultdict(dict))
    for folder, match in finished_runs(results):
        with open(folder / "eval.csv") as f:
            rows = list(csv.DictReader(f))
        steps = np.array([int(r["step"]) for r in rows])
        values = np.array([float(r[column]) for r in rows])
        runs[match["env"]][match["variant"]][int(match["seed"])] = (steps, values)
    return runs


def run_times(results: Path) -> dict[tuple[str, str, int], str]:
    """(env, variant, seed): the wall seconds of each finished run's done.json, marked where the invocation that
    finished it resumed a checkpoint (its time then covers only that last part)."""
    times = {}
    for folder, match in finished_runs(results):
        done = json.loads((folder / "done.json").read_text())
        wall = done.get("wall_s")
        cell = "–" if wall is None else f"{wall:.0f}" + (" (resumed: last part only)" if done.get("resumed") else "")
        times[(match["env"], match["variant"], int(match["seed"]))] = cell
    return times


def is_offline(runs, column: str) -> bool:
    """An offline grid: normalised scores, or only offline method names (disjoint from the online variants)."""
    return column == SCORE or all(v in OFFLINE_METHODS for per in runs.values() for v in per)


def curve_matrix(seeds: dict[int, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(steps common to every seed, returns of shape (seeds, steps))."""
    common = sorted(set.intersection(*[set(s.tolist()) for s, _ in seeds.values()]))
    matrix = np.stack([r[np.isin(s, common)] for s, r in seeds.values()])
    return np.array(common), matrix


def best_point(seeds) -> tuple[float, float]:
    """The paper's "best policy": the best point of the seed-averaged curve, and the std across seeds there."""
    _, matrix = curve_matrix(seeds)
    mean = matrix.mean(axis=0)
    i = int(np.argmax(mean))
    return float(mean[i]), float(matrix[:, i].std())


def table1(runs) -> dict:
    """{env: {variant: (best of the seed mean, std across seeds there, normalised score)}}.

    A task where every variant ties (InvertedPendulum: all at 1000) has no range to normalise by; it scores 0
    for everyone, as in the paper's Table 1, whose averages the authors' runs give only so."""
    out = {}
    for env, variants in runs.items():
        best = {variant: best_point(seeds) for variant, seeds in variants.items()}
        lo, hi = min(b for b, _ in best.values()), max(b for b, _ in best.values())
        out[env] = {v: (b, sd, 100.0 * (b - lo) / (hi - lo) if hi > lo else 0.0) for v, (b, sd) in best.items()}
    return out


def final_values(runs) -> dict[str, dict[str, np.ndarray]]:
    """{env: {variant: each seed's value at the last evaluation common to the variant's seeds}}."""
    return {env: {v: curve_matrix(seeds)[1][:, -1] for v, seeds in variants.items()} for env, variants in runs.items()}


def by_variant(per_env: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
    """{env: {variant: x}} turned into {variant: {env: x}}, the shape the IQM and P(X > Y) take."""
    out: dict = defaultdict(dict)
    for env, per_variant in per_env.items():
        for variant, x in per_variant.items():
            out[variant][env] = x
    return out


def final_scores(runs) -> dict[str, dict[str, np.ndarray]]:
    """{variant: {env: normalised final score of each seed}}, min-max per task across variants."""
    scores: dict = defaultdict(dict)
    for env, per_variant in final_values(runs).items():
        means = [x.mean() for x in per_variant.values()]
        lo, hi = min(means), max(means)
        for variant, x in per_variant.items():
            scores[variant][env] = 100.0 * (x - lo) / (hi - lo) if hi > lo else np.full_like(x, 100.0)
    return scores


def iqm(x: np.ndarray) -> float:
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
    samples = tuple(per_env.values())  # one sample per task: scipy resamples each on its own (stratified)
    point = iqm(np.concatenate(samples))
    return point, *bootstrap_ci(samples, lambda *s: iqm(np.concatenate(s)))


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) over all pairs of runs, ties counting one half (the Mann-Whitney U statistic / n m)."""
    diff = x[:, None] - y[None, :]
    return float((diff > 0).mean() + 0.5 * (diff == 0).mean())


def improvement_with_ci(x_per_env: dict, y_per_env: dict) -> tuple[float, float, float]:
    envs = sorted(set(x_per_env) & set(y_per_env))
    samples = tuple(a for env in envs for a in (x_per_env[env], y_per_env[env]))

    def statistic(*s):
        return float(np.mean([probability_of_improvement(s[2 * i], s[2 * i + 1]) for i in range(len(envs))]))

    return statistic(*samples), *bootstrap_ci(samples, statistic)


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
                    cells[base.upper()] = percent_of_full(variants[full], variants[ablated], aggregate)
            if cells:
                rows.append((aggregate, setting, cells))
    return rows


def authors_task(env: str, authors: dict | None) -> str | None:
    """The env id of the authors' runs on the same task as our ``env`` (HalfCheetah-v4 -> HalfCheetah-v3)."""
    return next((e for e in (authors or {}) if task(e) == task(env)), None)


def mean_interval(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column of (seeds, steps): the mean and its 95% t-interval over the seeds."""
    mean = matrix.mean(axis=0)
    half = stats.t.ppf(0.975, len(matrix) - 1) * matrix.std(axis=0, ddof=1) / math.sqrt(len(matrix))
    return mean, mean - half, mean + half


def panel_grid(panels: int, max_columns: int = 3) -> tuple[int, int]:
    """(rows, columns) for ``panels`` panels, at most ``max_columns`` across so that a figure about 900 pixels
    wide keeps readable panels, and balanced (4 panels: 2 x 2, not 3 + 1)."""
    rows = -(-panels // max_columns)
    return rows, -(-panels // rows)


def shared_legend(fig, loc: str = "outside lower center", **kwargs) -> None:
    """One legend for all panels, outside every axes so that it hides no curve: each label once, in the order
    the panels drew them (a variant has one colour in every panel)."""
    entries = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    fig.legend(entries.values(), entries.keys(), loc=loc, fontsize=8, title_fontsize=8, frameon=False, **kwargs)


def save_figure(fig, path: Path) -> None:
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def plot_curves(runs, variants: list[str], path: Path, title: str, xlabel: str = "training step",
                ylabel: str = "evaluation return", authors: dict | None = None) -> None:
    """One panel per task: each variant's seed mean and half a std (the paper's band); with ``authors``, their
    mean and its 95% interval over their seeds on the same task, dashed, up to our last step."""
    envs = [e for e in runs if any(v in runs[e] for v in variants)]
    rows, cols = panel_grid(len(envs))
    fig, axes = plt.subplots(rows, cols, figsize=(FIGURE_WIDTH, 1.3 + 2.6 * rows), squeeze=False,
                             layout="constrained")
    drawn_theirs = False
    for ax, env in zip(axes.flat, envs, strict=False):  # the grid may have spare axes
        theirs = authors_task(env, authors)
        last = max(curve_matrix(runs[env][v])[0][-1] for v in variants if v in runs[env])
        for i, variant in enumerate(variants):
            color = f"C{i % 10}"  # one colour per variant in every panel, also where another is missing
            if variant in runs[env]:
                steps, matrix = curve_matrix(runs[env][variant])
                mean, std = matrix.mean(axis=0), matrix.std(axis=0)
                ax.plot(steps, mean, color=color, label=f"{variant} ({len(matrix)})")
                ax.fill_between(steps, mean - std / 2, mean + std / 2, color=color, alpha=0.2)
            if theirs and variant in authors[theirs]:
                steps, matrix = curve_matrix(authors[theirs][variant])
                keep = steps <= last
                mean, low, high = (x[keep] for x in mean_interval(matrix))
                ax.plot(steps[keep], mean, color=color, linestyle="--", linewidth=1,
                        label=f"{variant}, authors ({len(matrix)})")
                ax.fill_between(steps[keep], low, high, color=color, alpha=0.08, hatch="//", linewidth=0)
                drawn_theirs = True
        ax.set_title("/\n".join(env.rsplit("/", 1)), fontsize=9)  # a dataset id on two lines fits its panel
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 150k, not 150000: the labels stay apart
        ax.tick_params(labelsize=8)
    for ax in list(axes.flat)[len(envs):]:
        ax.axis("off")
    drawn = [v for v in variants if any(v in runs[e] for e in envs)]
    key = "(n): seeds; band: half a std over seeds" + ("; hatched: the authors' 95% interval" if drawn_theirs else "")
    shared_legend(fig, ncols=min(4, len(drawn)), title=key)
    fig.suptitle(f"{title}; dashed: the authors' runs" if drawn_theirs else title, fontsize=10)
    save_figure(fig, path)


def number(x: float, digits: int) -> str:
    """x with ``digits`` decimals, never "-0.0"."""
    return f"{round(x, digits) + 0.0:.{digits}f}"


def interval(lo: float, hi: float, digits: int) -> str:
    """A confidence interval cell; bootstrap_ci leaves none where a task has a single run."""
    if math.isnan(lo):
        return "n/a (a task has one run)"
    return f"[{number(lo, digits)}, {number(hi, digits)}]"


def iqm_lines(scores, variants: list[str], heading: str, label=str) -> list[str]:
    """The IQM table of final scores ({variant: {env: scores}}), one row per variant."""
    lines = ["", f"## {heading}", "", "| variant | runs | IQM | 95% CI |", "|---|---|---|---|"]
    for v in variants:
        point, lo, hi = iqm_with_ci(scores[v])
        n = sum(len(x) for x in scores[v].values())
        lines.append(f"| {label(v)} | {n} | {number(point, 1)} | {interval(lo, hi, 1)} |")
    return lines


def improvement_lines(scores, pairs: list[tuple[str, str]], heading: str, label=str) -> list[str]:
    """The P(X > Y) table for each (X, Y) pair of variants; nothing without pairs."""
    if not pairs:
        return []
    lines = ["", f"## {heading}", "", "| comparison | P(X > Y) | 95% CI |", "|---|---|---|"]
    for x, y in pairs:
        point, lo, hi = improvement_with_ci(scores[x], scores[y])
        lines.append(f"| {label(x)} > {label(y)} | {number(point, 2)} | {interval(lo, hi, 2)} |")
    return lines


def table1_lines(runs, variants: list[str], heading: str, label=str) -> list[str]:
    """Table 1 over ``variants`` (the normalisation is across them) in markdown, with its normalised average."""
    t1 = table1({env: {v: per[v] for v in variants if v in per} for env, per in runs.items()})
    lines = [f"## {heading}", "", "| task | " + " | ".join(map(label, variants)) + " |",
             "|---|" + "---|" * len(variants)]
    for env, per in t1.items():
        cells = [f"{per[v][0]:.2f} ± {per[v][1]:.2f}" if v in per else "-" for v in variants]
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    averages = {v: np.mean([t1[env][v][2] for env in t1]) for v in variants if all(v in per for per in t1.values())}
    lines.append("| Avg (normalised) | " + " | ".join(f"{averages[v]:.2f}" if v in averages else "-"
                                                       for v in variants) + " |")
    return lines


def table2_lines(runs, env: str, agent: str) -> list[str]:
    """Table 2 of one task and agent in markdown; nothing when the grid has no ablation of it."""
    rows = table2(runs, env, agent)
    if not any(setting != "our" for _, setting, _ in rows):
        return []
    lines = ["", f"## Table 2: ablations of {agent} on {env} (percent of the full method)", "",
             "| aggregate | setting | ALH-g | ALH-a |", "|---|---|---|---|"]
    for aggregate, setting, cells in rows:
        lines.append(f"| {aggregate} | {setting} | " + " | ".join(
            f"{cells[k]:.2f}%" if k in cells else "-" for k in ("ALH-G", "ALH-A")) + " |")
    return lines


def per_seed_lines(runs, times: dict, steps: list[int] | None = None) -> list[str]:
    """Every run's evaluation return at ``steps`` (default: those nearest to 1/3, 2/3 and all of the budget) and
    its wall time: what the means and intervals above are made of."""
    lines = ["", "## Per seed", ""]
    for env, per in runs.items():
        at = steps or comparison_steps(per, {})
        lines += [f"| task | variant | seed | {' | '.join(f'@ {s}' for s in at)} | wall (s) |",
                  "|---|---|---|" + "---|" * (len(at) + 1)]
        for variant in sorted(per):
            for seed, (s, v) in sorted(per[variant].items()):
                cells = [f"{v[s == step][0]:.1f}" if step in s else "–" for step in at]
                wall = times.get((env, variant, seed), "–")
                lines.append(f"| {env} | {variant} | {seed} | {' | '.join(cells)} | {wall} |")
        lines.append("")
    return lines + ["Each run's mean evaluation return (eval.csv's `mean`, over its evaluation episodes) at those "
                    "steps, and the wall time of its done.json."]


def report(runs, out: Path, authors: dict | None = None, steps: list[int] | None = None,
           times: dict | None = None) -> str:
    """Tables 1 and 2, the final-score statistics and the curves of an online grid; ``authors`` (their runs,
    authors_runs.mujoco_runs()) adds their numbers at ``steps`` (default: 1/3, 2/3 and all of our budget) and
    their curves beside ours; ``times`` (run_times) adds the per-seed table."""
    variants = sorted({v for per in runs.values() for v in per})
    lines = table1_lines(runs, variants, "Table 1: best seed-averaged evaluation return")
    scores = final_scores(runs)
    lines += iqm_lines(scores, variants, "Final normalised scores: IQM with 95% stratified bootstrap CI")
    pairs = [(f"{a}-{m}", f"{a}-plain") for a in AGENTS for m in ("alh-g", "alh-a")
             if f"{a}-{m}" in scores and f"{a}-plain" in scores]
    lines += improvement_lines(scores, pairs, "Probability of improvement over the plain agent (final scores)")
    for env in runs:
        for agent in AGENTS:
            ablation_lines = table2_lines(runs, env, agent)
            if ablation_lines:
                lines += ablation_lines
                plot_curves({env: runs[env]}, [v for v in runs[env] if v.startswith(f"{agent}-alh")],
                            out / f"ablations_{agent}_{env}.png", f"{agent} ablations on {env}")
    for agent in AGENTS:
        main_variants = [f"{agent}-{m}" for m in ("plain", "alh-g", "alh-a") if f"{agent}-{m}" in variants]
        if main_variants:
            plot_curves(runs, main_variants, out / f"curves_{agent}.png", f"{agent.upper()}: plain, ALH-g and ALH-a",
                        authors=authors)
    if authors:
        lines += authors_comparison_lines(runs, authors, steps)
    if times is not None:
        lines += per_seed_lines(runs, times, steps)
    return "\n".join(lines) + "\n"


def dataset_order(dataset_id: str) -> tuple:
    """Environment, then the D4RL quality order (random ... expert), then the id: the paper's grouping."""
    name = dataset_id.split("/")[-1].rsplit("-v", 1)[0]
    quality = D4RL_QUALITIES.index(name) if name in D4RL_QUALITIES else len(D4RL_QUALITIES)
    return dataset_env(dataset_id), quality, dataset_id


def as_datasets(runs) -> dict:
    """Runs keyed by dataset id (folder names have '.' for '/'), in dataset_order."""
    by_id = {env.replace(".", "/"): per for env, per in runs.items()}
    return {d: by_id[d] for d in sorted(by_id, key=dataset_order)}


def table3(runs) -> dict[str, dict[str, tuple[float, float]]]:
    """{dataset: {method: (best point of the seed-averaged curve, std across seeds there)}}."""
    return {dataset: {m: best_point(seeds) for m, seeds in per.items()} for dataset, per in runs.items()}


def table3_averages(t3, methods: list[str]) -> list[tuple[str, dict[str, float]]]:
    """[(row label, {method: mean of its best scores})] per environment, then over every dataset; a method
    missing from one of a row's datasets gets no average there."""
    groups = defaultdict(list)
    for dataset in t3:
        groups[f"Avg {dataset_env(dataset)}"].append(dataset)
    groups["Avg all"] = list(t3)
    return [(label, {m: float(np.mean([t3[d][m][0] for d in datasets])) for m in methods
                     if all(m in t3[d] for d in datasets)}) for label, datasets in groups.items()]


ALL_DATASETS = "all datasets"


def table4(runs, base: str = "alh-bc") -> dict[str, dict[tuple[str, str], float]]:
    """{dataset, then ALL_DATASETS: {(aggregate, setting): percent of the full ``base`` (alh-bc or alh)}} over
    the datasets that have ``base`` and an ablation of it. ALL_DATASETS is the paper's Table 4: the curves
    averaged over the datasets that ran the setting, then Max and Average of that curve in percent."""
    out: dict = {}
    for dataset, per in runs.items():
        settings = {"our": base, **{s: f"{base}-{s}" for s in ABLATIONS if f"{base}-{s}" in per}}
        if base in per and len(settings) > 1:
            out[dataset] = {(aggregate, setting): percent_of_full(per[base], per[method], aggregate)
                            for aggregate in ("Max", "Average") for setting, method in settings.items()}
    if out:
        keys = [(a, s) for a in ("Max", "Average") for s in ("our", *ABLATIONS)
                if any((a, s) in cells for cells in out.values())]
        out[ALL_DATASETS] = {}
        for aggregate, setting in keys:
            method = base if setting == "our" else f"{base}-{setting}"
            datasets = [d for d in list(out) if d != ALL_DATASETS and (aggregate, setting) in out[d]]
            out[ALL_DATASETS][(aggregate, setting)] = percent_of_full(
                [runs[d][base] for d in datasets], [runs[d][method] for d in datasets], aggregate)
    return out


def table3_lines(runs, what: str, scored: bool, paper_row: bool = True) -> list[str]:
    """Table 3 in markdown, with the paper's published averages as a labelled reference row (``paper_row``)."""
    t3 = table3(runs)
    methods = [m for m in OFFLINE_MAIN_METHODS if any(m in per for per in t3.values())]
    if not methods:
        return []
    lines = [f"## Table 3: best seed-averaged {what}", "",
             "| dataset | " + " | ".join(LABELS[m] for m in methods) + " |", "|---|" + "---|" * len(methods)]
    for dataset, per in t3.items():
        cells = [f"{per[m][0]:.2f} ± {per[m][1]:.2f}" if m in per else "-" for m in methods]
        lines.append(f"| {dataset} | " + " | ".join(cells) + " |")
    for label, averages in table3_averages(t3, methods):
        lines.append(f"| {label} | " + " | ".join(f"{averages[m]:.2f}" if m in averages else "-" for m in methods)
                     + " |")
    paper = ", ".join(f"{LABELS[m]} {v}" for m, v in PAPER_TABLE3_AVERAGES.items())
    if not paper_row:
        return [*lines, "", "± is the std across seeds at the best point of the seed-averaged curve; 'Avg' rows "
                            "average the best scores."]
    if scored:
        lines.append("| *the paper's Avg All (published; D4RL -v2, 15 datasets, 1M steps): not ours* | "
                     + " | ".join(f"*{PAPER_TABLE3_AVERAGES[m]}*" for m in methods) + " |")
    else:
        lines += ["", f"The paper's published averages ({paper}; normalised scores on the 15 D4RL -v2 datasets) "
                      "are not comparable with raw returns."]
    lines += ["", "± is the std across seeds at the best point of the seed-averaged curve; 'Avg' rows average the "
                  "best scores. The italic row is the paper's Table 3 (published averages), not a result of ours."]
    return lines


def table4_lines(runs, what: str) -> list[str]:
    """Table 4 in markdown, for ALH+BC and for ALH: one column per dataset with ablations, then all of them."""
    lines = []
    for base in ("alh-bc", "alh"):
        t4 = table4(runs, base)
        if not t4:
            continue
        columns = list(t4)
        lines += ["", f"## Table 4: ablations of {LABELS[base]}, percent of the full {LABELS[base]} ({what})", "",
                  "| aggregate | setting | " + " | ".join(columns) + " |", "|---|---|" + "---|" * len(columns)]
        for aggregate, setting in t4[ALL_DATASETS]:
            cells = [f"{t4[c][(aggregate, setting)]:.2f}%" if (aggregate, setting) in t4[c] else "-" for c in columns]
            lines.append(f"| {aggregate} | {setting.replace('-', ' ')} | " + " | ".join(cells) + " |")
        lines += ["", f"Max: best point of the seed-averaged curve; Average: mean over the curve; '{ALL_DATASETS}' "
                      "(the paper's Table 4): the seed-averaged curves averaged over the datasets first."]
    return lines


def offline_report(runs, out: Path, scored: bool, authors: dict | None = None) -> str:
    """The paper's Appendix C from an offline grid: Tables 3 and 4, final-score IQM and P(X > TD3+BC), and the
    learning curves of Figures 11 and 12; ``authors`` (authors_runs.offline_runs()) adds their Table 3 cells
    and curves beside ours when the grid has normalised scores."""
    runs = as_datasets(runs)
    what = ("D4RL-normalised score" if scored
            else "evaluation return (raw returns: the datasets have no reference scores)")
    lines = table3_lines(runs, what, scored) + table4_lines(runs, what)
    present = {m for per in runs.values() for m in per}
    methods = [m for m in OFFLINE_METHODS if m in present]
    label = LABELS.get
    finals = by_variant(final_values(runs))
    short = "normalised scores" if scored else "raw returns: no reference scores"
    lines += iqm_lines(finals, methods, f"Final {short}: IQM with 95% bootstrap CI stratified by dataset", label)
    pairs = [(m, "td3-bc") for m in methods if m != "td3-bc"] if "td3-bc" in present else []
    lines += improvement_lines(finals, pairs, f"Probability of improvement over TD3+BC (final {short})", label)
    lines += ["", "A run's final value is its last evaluation. Each method is taken over the datasets it ran on (the "
                  "ablations: only theirs); P(X > Y) is averaged over the datasets both ran on."]
    ylabel = "normalised score" if scored else "evaluation return (raw)"
    main_methods = [m for m in OFFLINE_MAIN_METHODS if m in present]
    if main_methods:
        plot_curves(runs, main_methods, out / "offline_curves.png", "Offline learning curves", "gradient step", ylabel)
    ablated = {d: per for d, per in runs.items() if any(m in per for m in OFFLINE_ABLATIONS)}
    if ablated:
        plot_curves(ablated, ["alh-bc", "alh", *OFFLINE_ABLATIONS], out / "offline_ablations.png",
                    "Offline ablations of ALH+BC and ALH", "gradient step", ylabel)
    if authors and scored:
        lines += offline_authors_lines(runs, authors)
        plot_offline_beside_authors(runs, authors, main_methods, out / "offline_curves_authors.png")
    return "\n".join(lines) + "\n"


def values_at(seeds, step: int) -> np.ndarray:
    """Each seed's value at one evaluation step (every seed must have it)."""
    return np.array([r[s == step][0] for s, r in seeds.values()])


def difference_cell(x: np.ndarray, y: np.ndarray) -> str:
    """mean(x) - mean(y) with a 95% percentile-bootstrap interval, each group resampled on its own."""
    point = float(x.mean() - y.mean())
    lo, hi = bootstrap_ci((x, y), lambda a, b: float(np.mean(a) - np.mean(b)))
    return f"{number(point, 1)} {interval(lo, hi, 1)}"


def comparison_steps(ours: dict, theirs: dict, fractions=(1 / 3, 2 / 3, 1.0)) -> list[int]:
    """The evaluation steps, among those every run of ours and of theirs has, nearest to ``fractions`` of the
    last step every run of ours has."""
    steps = [set(s.tolist()) for per in (ours, theirs) for seeds in per.values() for s, _ in seeds.values()]
    ours_last = min(int(s[-1]) for seeds in ours.values() for s, _ in seeds.values())
    common = sorted(x for x in set.intersection(*steps) if 0 < x <= ours_last)
    return sorted({min(common, key=lambda c: abs(c - q * ours_last)) for q in fractions}) if common else []


def authors_comparison_lines(runs, authors, steps: list[int] | None = None) -> list[str]:
    """Per task and variant of our grid that the authors ran: our mean ± std beside theirs at ``steps`` (default:
    those nearest to 1/3, 2/3 and all of our budget), and each ALH variant minus the plain agent of the same
    learner with a bootstrap interval, ours and theirs."""
    lines = ["", f"## Beside the authors' runs ({SOURCE})", "",
             "| task | variant | step | ours | authors | ours: minus plain [95% CI] | authors: minus plain [95% CI] |",
             "|---|---|---|---|---|---|---|"]
    compared = []
    for env, per in runs.items():
        theirs_env = authors_task(env, authors)
        if theirs_env is None:
            continue
        theirs = {v: authors[theirs_env][v] for v in per if v in authors[theirs_env]}
        compared.append(f"{env} beside their {theirs_env}")
        for step in steps or comparison_steps(per, theirs):
            for variant in sorted(per):
                plain = variant.split("-")[0] + "-plain"
                cells = []
                for group in (per, theirs):
                    x = values_at(group[variant], step) if variant in group else None
                    cells.append("–" if x is None else f"{x.mean():.1f} ± {x.std():.1f} ({len(x)})")
                for group in (per, theirs):
                    cells.append("–" if variant == plain or plain not in group or variant not in group
                                 else difference_cell(values_at(group[variant], step), values_at(group[plain], step)))
                lines.append(f"| {env} | {variant} | {step} | " + " | ".join(cells) + " |")
    if not compared:
        return []
    at = ("the steps " + ", ".join(map(str, steps)) if steps
          else "the steps nearest to 1/3, 2/3 and all of our budget")
    return lines + ["", f"Mean ± std over seeds (number of seeds) of the evaluation return at {at}; 'minus plain': "
                        "the variant's mean minus the plain agent's of "
                        "the same learner at that step, with a 95% percentile-bootstrap interval (each group's seeds "
                        f"resampled on their own, {BOOTSTRAP_RESAMPLES} resamples); '–' in the authors' columns: a "
                        "variant they did not run (SAC, say). Tasks: " + "; ".join(compared)
                    + ". Theirs are the old gym v3 tasks through mujoco-py, ours Gymnasium's v4: the same task and "
                      "reward, another simulator binding."]


def authors_dataset(dataset: str, authors: dict) -> str | None:
    """The authors' D4RL dataset of the same environment and quality as our ``dataset`` (ns/env/quality-vN)."""
    env, name = dataset_env(dataset), dataset.split("/")[-1].rsplit("-v", 1)[0]
    return next((d for d in authors if dataset_env(d) == env and d.split("/")[-1].rsplit("-v", 1)[0] == name), None)


def offline_authors_lines(runs, authors) -> list[str]:
    """Our Table 3 cells beside the authors' cell on the D4RL dataset of the same environment and quality, their
    best over 1M steps and their score at our last step."""
    lines = ["", f"## Table 3 beside the authors' runs ({SOURCE})", "",
             "**Their datasets are D4RL's -v2, ours are made on this machine** (another behaviour policy, another "
             "size): a cell of ours and theirs are not the same experiment, only the same kind of dataset.", "",
             "| our dataset | method | ours: best (our budget) | authors' dataset | authors: best over 1M "
             "| authors at our last step |", "|---|---|---|---|---|---|"]
    rows = 0
    for dataset, per in runs.items():
        theirs = authors_dataset(dataset, authors)
        if theirs is None:
            continue
        for method in [m for m in OFFLINE_MAIN_METHODS if m in per and m in authors[theirs]]:
            best, sd = best_point(per[method])
            last = int(curve_matrix(per[method])[0][-1])
            their_best, their_sd = best_point(authors[theirs][method])
            steps, matrix = curve_matrix(authors[theirs][method])
            at = (f"{matrix[:, steps == last].mean():.2f} ± {matrix[:, steps == last].std():.2f} (step {last})"
                  if last in steps else "–")
            lines.append(f"| {dataset} | {LABELS[method]} | {best:.2f} ± {sd:.2f} | {theirs} "
                         f"| {their_best:.2f} ± {their_sd:.2f} | {at} |")
            rows += 1
    return lines + ["", "Best point of the seed-averaged normalised-score curve ± the std across seeds there."] \
        if rows else []


def plot_offline_beside_authors(runs, authors, methods: list[str], path: Path) -> None:
    """Per dataset of ours with a D4RL counterpart: our curves (solid) and the authors' (dashed) over gradient
    steps on a log scale, so that our short budget and their 1M steps are both readable."""
    pairs = [(d, authors_dataset(d, authors)) for d in runs if authors_dataset(d, authors)]
    if not pairs:
        return
    rows, cols = panel_grid(len(pairs))
    fig, axes = plt.subplots(rows, cols, figsize=(FIGURE_WIDTH, 1.5 + 2.6 * rows), squeeze=False,
                             layout="constrained")
    for ax, (dataset, theirs) in zip(axes.flat, pairs, strict=False):  # the grid may have spare axes
        for i, method in enumerate(methods):
            for group, style, who in ((runs[dataset], "-", "ours"), (authors[theirs], "--", "authors")):
                if method in group:
                    steps, matrix = curve_matrix(group[method])
                    keep = steps > 0
                    ax.plot(steps[keep], matrix.mean(axis=0)[keep], style, color=f"C{i}", linewidth=1,
                            label=f"{LABELS[method]}, {who} ({len(matrix)})")
        ax.set_xscale("log")
        ax.set_title(f"{dataset}\nbeside {theirs}", fontsize=8)
        ax.set_xlabel("gradient step (log scale)", fontsize=8)
        ax.set_ylabel("normalised score", fontsize=8)
        ax.tick_params(labelsize=8)
    for ax in list(axes.flat)[len(pairs):]:
        ax.axis("off")
    shared_legend(fig, ncols=min(4, len(methods)), title="(n): seeds")
    fig.suptitle("Offline, means over seeds: ours (solid), the authors' on D4RL (dashed)", fontsize=10)
    save_figure(fig, path)


PAPER_TASKS = ["HalfCheetah-v3", "Hopper-v3", "Walker2d-v3", "Ant-v3", "Humanoid-v3", "Reacher-v2",
               "InvertedDoublePendulum-v2", "InvertedPendulum-v2"]
PAPER_TABLE1 = ["td3-alh-a", "td3-alh-g", "td3-plain", "mbpo", "ddpg-plain", "ppo"]  # the paper's column order
ALH_PAIRS = [(agent, mode) for agent in ("td3", "ddpg") for mode in ("alh-g", "alh-a")]
TABLE1_LABELS = {"td3-alh-a": "ALH-a", "td3-alh-g": "ALH-g", "td3-plain": "TD3", "mbpo": "MBPO", "ddpg-plain": "DDPG",
                 "ppo": "PPO", "ddpg-alh-a": "DDPG ALH-a", "ddpg-alh-g": "DDPG ALH-g"}
# The paper's Table 4 as printed: (aggregate, setting) -> (ALH+BC, ALH) percent; its Max row is not what the
# authors' files give (see the README), so the authors' report prints it beside the computed one.
PAPER_TABLE4 = {("Max", "no-detach"): (36.92, 2.56), ("Max", "no-localization"): (99.43, 114.78),
                ("Max", "no-adaptation"): (101.43, 100.63), ("Average", "no-detach"): (30.98, -5.92),
                ("Average", "no-localization"): (99.70, 88.31), ("Average", "no-adaptation"): (97.98, 98.62)}


AUTHORS_PAGE = "docs/authors_tables.md"  # authors_report(), committed: a reader sees it without running anything


def authors_report() -> str:
    """The paper's Tables 1 to 4 from the authors' published runs alone, with this file's aggregation."""
    online = mujoco_runs()
    online = {env: online[env] for env in PAPER_TASKS}
    offline = as_datasets(offline_runs())
    lines = ["# The paper's tables from the authors' published runs", "",
             "Tables 1 to 4 of \"Augmenting Decision with Hypothesis in Reinforcement Learning\" (ICML 2024) from "
             f"the per-seed evaluation results its authors published ({SOURCE}), which "
             "[experiments/reference/authors](../experiments/reference/authors/README.md) holds as CSV with their "
             "provenance: every number here comes from the authors' runs, none from a run of this project. Their "
             "tasks are gym's v2/v3 (mujoco-py) and D4RL's -v2 datasets; a cell is the best point of the "
             "seed-averaged curve up to 1M steps, ± the std across seeds there. Where these cells and the printed "
             "tables differ, [the README](../README.md#the-papers-tables-from-the-authors-own-runs) lists it.", "",
             f"Regenerate this page with `python experiments/aggregate.py --authors --out {AUTHORS_PAGE}`.", ""]
    lines += table1_lines(online, PAPER_TABLE1, "Table 1: TD3 with ALH and the baselines (the paper's columns)",
                          TABLE1_LABELS.get)
    lines += ["", *table1_lines(online, ["ddpg-alh-a", "ddpg-alh-g", "ddpg-plain"],
                                "Table 1, DDPG with ALH (in their files, not in the paper; normalised among these "
                                "three)", TABLE1_LABELS.get)]
    lines += ["", "## ALH minus the plain agent at 1M steps, per task (their seeds)", "",
              "| task | " + " | ".join(f"{a}-{m} - {a}-plain" for a, m in ALH_PAIRS) + " |", "|---|---|---|---|---|"]
    for env, per in online.items():
        cells = [difference_cell(values_at(per[f"{a}-{m}"], PAPER_STEPS), values_at(per[f"{a}-plain"], PAPER_STEPS))
                 for a, m in ALH_PAIRS]
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    lines += ["", "Mean final return of the ALH variant minus the plain agent's, 10 seeds each, with a 95% "
                  "percentile-bootstrap interval (each group's seeds resampled on their own); an interval that "
                  "holds 0 does not tell the two apart."]
    lines += table2_lines(online, "HalfCheetah-v3", "td3")
    lines += ["", *table3_lines(offline, "D4RL-normalised score (5 seeds, 1M gradient steps)", True, paper_row=False)]
    lines += table4_lines(offline, "D4RL-normalised score, the five halfcheetah datasets")
    t4 = {base: table4(offline, base)[ALL_DATASETS] for base in ("alh-bc", "alh")}
    lines += ["", "## Table 4: the authors' files against the printed table", "",
              "| aggregate | setting | ALH+BC, files | ALH+BC, printed | ALH, files | ALH, printed |",
              "|---|---|---|---|---|---|"]
    for (aggregate, setting), printed in PAPER_TABLE4.items():
        lines.append(f"| {aggregate} | {setting.replace('-', ' ')} | {t4['alh-bc'][(aggregate, setting)]:.2f}% "
                     f"| {printed[0]:.2f}% | {t4['alh'][(aggregate, setting)]:.2f}% | {printed[1]:.2f}% |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, help="a results folder of experiments/sweep.py")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"default: <results>/aggregate; with --authors, a markdown file to write ({AUTHORS_PAGE})")
    parser.add_argument("--authors", action="store_true",
                        help="print the paper's Tables 1 to 4 from the authors' published runs alone "
                             "(experiments/reference/authors); no --results needed")
    parser.add_argument("--compare-at", type=int, nargs="+", default=None, metavar="STEP",
                        help="online: the evaluation steps at which ours and the authors' runs are compared (default: "
                             "those nearest to 1/3, 2/3 and all of our budget)")
    parser.add_argument("--beside-authors", action=argparse.BooleanOptionalAction, default=True,
                        help="put the authors' runs of the same tasks beside ours in the report of --results")
    opts = parser.parse_args(argv)
    if opts.authors:
        text = authors_report()
        if opts.out:
            opts.out.write_text(text)
        print(text)
        return
    if opts.results is None:
        parser.error("give --results DIR (a sweep's results folder), or --authors")
    out = opts.out or opts.results / "aggregate"
    out.mkdir(parents=True, exist_ok=True)
    column = value_column(opts.results)
    runs = load(opts.results, column)
    if is_offline(runs, column):
        text = offline_report(runs, out, column == SCORE, offline_runs() if opts.beside_authors else None)
    else:
        text = report(runs, out, mujoco_runs() if opts.beside_authors else None, opts.compare_at,
                      run_times(opts.results))
    (out / "results.md").write_text(text)
    print(text)
    print(f"written to {out}")


if __name__ == "__main__":
    sys.exit(main())
