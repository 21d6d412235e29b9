"""The report of an offline sweep (the paper's Appendix C): Tables 3 and 4, the final-score IQM and P(X > TD3+BC),
the authors' Table 3 cells beside ours, and the learning curves of Figures 11 and 12.
experiments/aggregate.py's docstring says what each table holds."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from cleanrl_alh.plumbing.eval_csv import SCORE
from experiments.offline.figures import plot_offline_beside_authors
from experiments.offline.grid import (  # one list of offline methods and datasets, the grid's
    D4RL_QUALITIES,
    OFFLINE_ABLATIONS,
    OFFLINE_MAIN_METHODS,
    OFFLINE_METHODS,
    authors_dataset,
    dataset_env,
)
from experiments.shared.authors_runs import SOURCE
from experiments.shared.grids import ABLATION_SETTINGS
from experiments.shared.score_tables import improvement_lines, iqm_lines
from experiments.shared.stats import best_point, curve_matrix, final_values, percent_of_full
from experiments.shared.sweep_figures import plot_curves

LABELS = {"alh-bc": "ALH+BC", "alh": "ALH", "td3-bc": "TD3+BC", "bc": "BC",
          **{f"alh-bc-{a}": f"ALH+BC, {a.replace('-', ' ')}" for a in ABLATION_SETTINGS},
          **{f"alh-{a}": f"ALH, {a.replace('-', ' ')}" for a in ABLATION_SETTINGS}}
# The paper's Table 3, "Avg All" row (15 D4RL -v2 datasets, 1M steps): a published reference point, not ours.
PAPER_TABLE3_AVERAGES = {"alh-bc": 74.63, "alh": 25.81, "td3-bc": 76.80, "bc": 64.12}  # as the paper prints them
ALL_DATASETS = "all datasets"


def is_offline(runs, column: str) -> bool:
    """An offline grid: normalised scores, or only offline method names (disjoint from the online variants)."""
    return column == SCORE or all(v in OFFLINE_METHODS for per in runs.values() for v in per)


def dataset_order(dataset_id: str) -> tuple:
    """Environment, then the D4RL quality order (random ... expert), then the id: the paper's grouping."""
    name = dataset_id.split("/")[-1].rsplit("-v", 1)[0]
    quality = D4RL_QUALITIES.index(name) if name in D4RL_QUALITIES else len(D4RL_QUALITIES)
    return dataset_env(dataset_id), quality, dataset_id


def as_datasets(runs) -> dict:
    """Runs keyed by dataset id (folder names have '.' for '/'), in dataset_order."""
    by_id = {env.replace(".", "/"): per for env, per in runs.items()}
    return {d: by_id[d] for d in sorted(by_id, key=dataset_order)}


def by_variant(per_env: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
    """{env: {variant: x}} turned into {variant: {env: x}}, the shape the IQM and P(X > Y) take."""
    out: dict = defaultdict(dict)
    for env, per_variant in per_env.items():
        for variant, x in per_variant.items():
            out[variant][env] = x
    return out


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


def table4(runs, base: str = "alh-bc") -> dict[str, dict[tuple[str, str], float]]:
    """{dataset, then ALL_DATASETS: {(aggregate, setting): percent of the full ``base`` (alh-bc or alh)}} over
    the datasets that have ``base`` and an ablation of it. ALL_DATASETS is the paper's Table 4: the curves
    averaged over the datasets that ran the setting, then Max and Average of that curve in percent."""
    out: dict = {}
    for dataset, per in runs.items():
        settings = {"our": base, **{s: f"{base}-{s}" for s in ABLATION_SETTINGS if f"{base}-{s}" in per}}
        if base in per and len(settings) > 1:
            out[dataset] = {(aggregate, setting): percent_of_full(per[base], per[method], aggregate)
                            for aggregate in ("Max", "Average") for setting, method in settings.items()}
    if out:
        keys = [(a, s) for a in ("Max", "Average") for s in ("our", *ABLATION_SETTINGS)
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
    paper = ", ".join(f"{LABELS[m]} {v:.2f}" for m, v in PAPER_TABLE3_AVERAGES.items())
    if not paper_row:
        return [*lines, "", "± is the std across seeds at the best point of the seed-averaged curve; 'Avg' rows "
                            "average the best scores."]
    if scored:
        lines.append("| *the paper's Avg All (published; D4RL -v2, 15 datasets, 1M steps): not ours* | "
                     + " | ".join(f"*{PAPER_TABLE3_AVERAGES[m]:.2f}*" for m in methods) + " |")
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


def report(runs, out: Path, scored: bool, authors: dict | None = None) -> str:
    """The markdown of the paper's Appendix C from an offline grid: Tables 3 and 4, final-score IQM and
    P(X > TD3+BC), with the learning curves of Figures 11 and 12 drawn into ``out``; ``authors``
    (authors_runs.offline_runs()) adds their Table 3 cells and curves beside ours when the grid has normalised
    scores (``scored``)."""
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
        plot_offline_beside_authors(runs, authors, main_methods, out / "offline_curves_authors.png", LABELS.get)
    return "\n".join(lines) + "\n"
