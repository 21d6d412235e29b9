"""The report of an online sweep (MuJoCo, paper Sec. 4.3, 4.4, App. B): Tables 1 and 2, the final-score IQM and
probability of improvement, the per-seed table, the authors' runs beside ours, and the learning curves.
experiments/aggregate.py's docstring says what each table holds."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.mujoco.grid import INPUT_VARIANTS
from experiments.shared.authors_runs import SOURCE, authors_task
from experiments.shared.grids import ABLATION_SETTINGS
from experiments.shared.runs import read_done, sweep_runs
from experiments.shared.score_tables import improvement_lines, iqm_lines
from experiments.shared.stats import (
    best_point,
    difference_test,
    final_values,
    percent_of_full,
    values_at,
)
from experiments.shared.sweep_figures import plot_curves

AGENTS = ("td3", "ddpg", "sac")
# The variants' names in the tables of the authors' page and family H, the paper's where it has them.
TABLE1_LABELS = {"td3-alh-a": "ALH-a", "td3-alh-g": "ALH-g", "td3-plain": "TD3", "mbpo": "MBPO", "ddpg-plain": "DDPG",
                 "ppo": "PPO", "ddpg-alh-a": "DDPG ALH-a", "ddpg-alh-g": "DDPG ALH-g", "td3-plain-norm": "TD3 norm",
                 "td3-alh-a-norm-m-raw": "ALH-a norm, M raw", "td3-alh-a-norm": "ALH-a norm",
                 "td3-plain-constant-h": "TD3 constant h"}


def run_times(results: Path) -> dict[tuple[str, str, int], str]:
    """(env, variant, seed): the wall seconds of each finished run's done.json, marked where the invocation that
    finished it resumed a checkpoint (its time then covers only that last part)."""
    times = {}
    for folder, env, variant, seed in sweep_runs(results):
        done = read_done(folder)
        wall = done.get("wall_s")
        cell = "–" if wall is None else f"{wall:.0f}" + (" (resumed: last part only)" if done.get("resumed") else "")
        times[(env, variant, seed)] = cell
    return times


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


def final_scores(runs) -> dict[str, dict[str, np.ndarray]]:
    """{variant: {env: normalised final score of each seed}}, min-max per task across variants."""
    scores: dict = defaultdict(dict)
    for env, per_variant in final_values(runs).items():
        means = [x.mean() for x in per_variant.values()]
        lo, hi = min(means), max(means)
        for variant, x in per_variant.items():
            scores[variant][env] = 100.0 * (x - lo) / (hi - lo) if hi > lo else np.full_like(x, 100.0)
    return scores


def table2(runs, env: str, agent: str) -> list[tuple[str, str, dict[str, float]]]:
    """[(aggregate, setting, {'ALH-g': percent, 'ALH-a': percent})] for one env and agent."""
    variants = runs[env]
    rows = []
    for aggregate in ("Max", "Average"):
        for setting in ("our", *ABLATION_SETTINGS):
            cells = {}
            for base in ("alh-g", "alh-a"):
                full, ablated = f"{agent}-{base}", f"{agent}-{base}" + ("" if setting == "our" else f"-{setting}")
                if full in variants and ablated in variants:
                    cells[base.upper()] = percent_of_full(variants[full], variants[ablated], aggregate)
            if cells:
                rows.append((aggregate, setting, cells))
    return rows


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


def difference_cell(x: np.ndarray, y: np.ndarray) -> str:
    """mean(x) - mean(y), its 95% Welch t-interval and the exact two-sided permutation p (stats.difference_test)."""
    point, lo, hi, p = difference_test(x, y)
    return f"{point:+.1f} [{lo:.1f}, {hi:.1f}], {p_value(p)}"


def p_value(p: float) -> str:
    return "p < 0.001" if p < 0.001 else f"p {p:.3f}"


def evaluated_steps(*groups: dict) -> set[int]:
    """The evaluation steps that every run of ``groups`` ({variant: {seed: (steps, values)}} each) has."""
    return set.intersection(*(set(s.tolist()) for per in groups for seeds in per.values() for s, _ in seeds.values()))


def comparison_steps(ours: dict, theirs: dict, fractions=(1 / 3, 2 / 3, 1.0)) -> list[int]:
    """The evaluation steps, among those every run of ours and of theirs has, nearest to ``fractions`` of the
    last step every run of ours has."""
    ours_last = min(int(s[-1]) for seeds in ours.values() for s, _ in seeds.values())
    common = sorted(x for x in evaluated_steps(ours, theirs) if 0 < x <= ours_last)
    return sorted({min(common, key=lambda c: abs(c - q * ours_last)) for q in fractions}) if common else []


def authors_comparison_lines(runs, authors, steps: list[int] | None = None) -> list[str]:
    """Per task and variant of our grid that the authors ran: our mean ± std beside theirs at ``steps`` (default:
    those nearest to 1/3, 2/3 and all of our budget), and each ALH variant minus the plain agent of the same
    learner with its Welch interval and permutation p, ours and theirs."""
    lines = ["", f"## Beside the authors' runs ({SOURCE})", "",
             "| task | variant | step | ours | authors | ours: minus plain [95% Welch CI], p "
             "| authors: minus plain [95% Welch CI], p |",
             "|---|---|---|---|---|---|---|"]
    compared = []
    for env, per in runs.items():
        theirs_env = authors_task(env, authors)
        if theirs_env is None:
            continue
        theirs = {v: authors[theirs_env][v] for v in per if v in authors[theirs_env]}
        compared.append(f"{env} beside their {theirs_env}")
        for step in steps or comparison_steps(per, theirs):
            # a variant without that step (theirs, at a step given by --compare-at that they did not evaluate) is '–'
            at_step = [{v: seeds for v, seeds in group.items() if all(step in s for s, _ in seeds.values())}
                       for group in (per, theirs)]
            for variant in sorted(per):
                plain = variant.split("-")[0] + "-plain"
                cells = []
                for group in at_step:
                    x = values_at(group[variant], step) if variant in group else None
                    cells.append("–" if x is None else f"{x.mean():.1f} ± {x.std():.1f} ({len(x)})")
                for group in at_step:
                    cells.append("–" if variant == plain or plain not in group or variant not in group
                                 else difference_cell(values_at(group[variant], step), values_at(group[plain], step)))
                lines.append(f"| {env} | {variant} | {step} | " + " | ".join(cells) + " |")
    if not compared:
        return []
    at = ("the steps " + ", ".join(map(str, steps)) if steps
          else "the steps nearest to 1/3, 2/3 and all of our budget")
    return lines + ["", f"Mean ± std over seeds (number of seeds; std with ddof = 0, as the paper's tables) of the "
                        f"evaluation return at {at}; 'minus plain': the variant's mean minus the plain agent's of "
                        "the same learner at that step, with its 95% Welch t-interval and the two-sided p of the exact "
                        "permutation test of the difference in means (stats.difference_test); '–' in the authors' "
                        "columns: a variant they did not run (SAC, say). Tasks: " + "; ".join(compared)
                    + ". Theirs are the old gym v3 tasks through mujoco-py, ours Gymnasium's v4: the same task and "
                      "reward, another simulator binding."]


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
    """The markdown of Tables 1 and 2 and the final-score statistics of an online grid, its curves drawn into
    ``out``; ``authors`` (their runs, authors_runs.mujoco_runs()) adds their numbers at ``steps`` (default: 1/3,
    2/3 and all of our budget) and their curves beside ours; ``times`` (run_times) adds the per-seed table."""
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
    input_variants = [v for v in INPUT_VARIANTS if v in variants]
    if input_variants:  # the HalfCheetah grid's input controls, beside raw TD3 and ALH-a (docs/mujoco.md)
        plot_curves(runs, [v for v in ("td3-plain", "td3-alh-a") if v in variants] + input_variants,
                    out / "curves_td3_inputs.png", "TD3 and ALH-a: raw or standardised inputs, and a constant h",
                    authors=authors)
    if authors:
        lines += authors_comparison_lines(runs, authors, steps)
    if times is not None:
        lines += per_seed_lines(runs, times, steps)
    return "\n".join(lines) + "\n"
