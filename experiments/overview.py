"""The reproduction at a glance, the README's one figure: ALH minus TD3 on HalfCheetah-v4 and Hopper-v4 at the steps
the MuJoCo reports compare, ours beside the authors' runs, with Welch 95% intervals; and the case study's arrival
rate at s = 480 by 50k per agent, with Wilson 95% intervals, ours beside the authors' where they ran the agent.

    python -m experiments.overview                    # docs/overview.png from the committed results
    python -m experiments.overview --out /tmp/overview.png --case-study DIR [DIR ...]

It reads the committed results folders (sweep_halfcheetah-150k, sweep_hopper-200k, the input grid's raw TD3 and
ALH-a in sweep_halfcheetah-150k-norm, drawn as squares, and the case-study folders given with --case-study; an agent
found in several is taken from the first) and the authors' runs in
experiments/reference/authors; every number it draws is in the reports of docs/mujoco.md and docs/case_study.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.case_study.runs import LABELS, arrivals_by, load_results
from experiments.mujoco.report import TABLE1_LABELS
from experiments.shared.authors_runs import case_study_runs, mujoco_runs
from experiments.shared.figures import Style, plt, save_png
from experiments.shared.runner import ROOT
from experiments.shared.runs import sweep_curves
from experiments.shared.stats import values_at, welch_interval, wilson_interval

RESULTS = ROOT / "experiments" / "results"
TASKS = {"HalfCheetah-v4": ("sweep_halfcheetah-150k", "HalfCheetah-v3", [50_000, 100_000, 150_000]),
         "Hopper-v4": ("sweep_hopper-200k", "Hopper-v3", [100_000, 150_000, 200_000])}
# the same two raw arms again on ten seeds of a later revision: the figure shows whether a gap comes again
RERUNS = {"HalfCheetah-v4": ("sweep_halfcheetah-150k-norm", "ours, input grid")}
VARIANTS = {"td3-alh-g": "ALH-g", "td3-alh-a": "ALH-a"}
COLOURS = {"td3-alh-g": "tab:blue", "td3-alh-a": "tab:orange"}
CASE_STUDY_DEFAULT = [RESULTS / "case_study_controls", RESULTS / "case_study_input_scale",
                      RESULTS / "case_study_raw_rerun"]
ARRIVAL_BY = 50_000
OVERVIEW = Style(dpi=100, width=9.0)


def mujoco_differences(results: Path, task: str, authors: dict, authors_task: str, steps: list[int]) -> list[tuple]:
    """(variant, step, ours, theirs) of each ALH variant minus TD3 at each step: (difference of means, Welch 95%
    interval, the variant's seeds, TD3's seeds) or None where that side has no such runs."""
    ours = sweep_curves(results).get(task, {}) if results.is_dir() else {}
    theirs = authors[authors_task]
    rows = []
    for variant in VARIANTS:
        for step in steps:
            cells = []
            for group in (ours, theirs):
                if variant in group and "td3-plain" in group:
                    x, y = values_at(group[variant], step), values_at(group["td3-plain"], step)
                    cells.append((*welch_interval(x, y), len(x), len(y)))
                else:
                    cells.append(None)
            rows.append((variant, step, *cells))
    return rows


def arrival_rates(runs: dict, limit: int = ARRIVAL_BY) -> dict[str, tuple[float, float, float, int, int]]:
    """{agent: (rate, Wilson low, Wilson high, arrivals, seeds)} of the non-bias runs, arrivals by ``limit``."""
    out = {}
    for (agent, scheme), seeds in runs.items():
        if scheme != "non-bias":
            continue
        k, n = len(arrivals_by(seeds, limit)), len(seeds)
        out[agent] = (k / n, *wilson_interval(k, n), k, n)
    return out


def case_study(folders: list[Path]) -> dict:
    """{(agent, scheme): runs}, each agent from the first folder that has it."""
    runs = {}
    for folder in folders:
        if folder.is_dir():
            for key, seeds in load_results(folder).items():
                runs.setdefault(key, seeds)
    return runs


def seed_counts(seeds: dict) -> str:
    """One line per side: "ours 5 seeds", or each variant's count where that side's variants differ."""
    parts = []
    for who, counts in seeds.items():
        if len(set(counts.values())) == 1:
            parts.append(f"{who} {next(iter(counts.values()))} seeds")
        else:
            parts.append(f"{who}: " + ", ".join(f"{TABLE1_LABELS[v]} {n}" for v, n in counts.items()))
    return "\n".join(parts)


def draw(folders: list[Path], out: Path) -> None:
    authors = mujoco_runs()
    fig, axes = plt.subplots(1, 3, figsize=(OVERVIEW.width, 4.4), layout="constrained",
                             gridspec_kw={"width_ratios": [1, 1, 1.35]})
    for ax, (task, (folder, authors_task, steps)) in zip(axes, TASKS.items(), strict=False):
        seeds = {}  # {side: {variant: seeds}}, for the title: a sweep can be part way to its seeds
        rerun, rerun_label = RERUNS.get(task, (None, None))
        reruns = {(v, s): again for v, s, again, _ in
                  (mujoco_differences(RESULTS / rerun, task, authors, authors_task, steps) if rerun else [])}
        for variant, step, ours, theirs in mujoco_differences(RESULTS / folder, task, authors, authors_task, steps):
            x = steps.index(step) + (-0.25 if variant == "td3-alh-g" else 0.0)
            for offset, cell, fill, who, marker in ((0.0, ours, True, "ours", "o"),
                                                    (0.1, theirs, False, "authors'", "o"),
                                                    (0.2, reruns.get((variant, step)), True, rerun_label, "s")):
                if cell is None:
                    continue
                diff, low, high, n, n_td3 = cell
                seeds.setdefault(who, {}).update({"td3-plain": n_td3, variant: n})
                ax.errorbar(x + offset, diff, yerr=[[diff - low], [high - diff]], fmt=marker, ms=4, capsize=2,
                            color=COLOURS[variant], mfc=COLOURS[variant] if fill else "white",
                            label=f"{VARIANTS[variant]}, {who}")
        ax.axhline(0, color="0.5", lw=0.8)
        ax.set_xticks(range(len(steps)), [f"{s // 1000}k" for s in steps])
        ax.set_title(f"{task}: ALH minus TD3\n{seed_counts(seeds)}", fontsize=8)
        ax.set_xlabel("training step", fontsize=8)
        ax.tick_params(labelsize=8)
    axes[0].set_ylabel("evaluation return, 95% Welch CI", fontsize=8)
    unique = {}
    for ax in axes[:2]:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            unique.setdefault(label, handle)
    fig.legend(unique.values(), unique.keys(), loc="outside lower left", fontsize=7, ncols=2, frameon=False)

    ax = axes[2]
    ours, theirs = arrival_rates(case_study(folders)), arrival_rates(case_study_runs())
    agents = [a for a in LABELS if a in ours and not a.startswith("sac")] + \
             [a for a in ours if a not in LABELS and not a.startswith("sac")]
    for y, agent in enumerate(agents):  # ours and theirs 0.44 of a row apart, so that their two labels never meet
        for offset, rates, fill in ((0.22, ours, True), (-0.22, theirs, False)):
            if agent not in rates:
                continue
            rate, low, high, k, n = rates[agent]
            ax.errorbar(rate, y + offset, xerr=[[rate - low], [high - rate]], fmt="o", ms=4, capsize=2,
                        color="tab:green" if fill else "0.3", mfc="tab:green" if fill else "white")
            ax.annotate(f"{k}/{n}", (high, y + offset), xytext=(3, 0), textcoords="offset points", fontsize=7,
                        va="center")
    ax.set_yticks(range(len(agents)), [LABELS.get(a, a) for a in agents], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(0, 1.12)
    ax.set_xlabel(f"seeds at s = 480 by {ARRIVAL_BY // 1000}k, 95% Wilson CI", fontsize=8)
    ax.set_title("Case study: arrival at s = 480", fontsize=9)
    ax.tick_params(axis="x", labelsize=8)
    marks = [ax.plot([], [], "o", color="tab:green")[0], ax.plot([], [], "o", color="0.3", mfc="white")[0]]
    fig.legend(marks, ["case study, ours", "case study, authors' runs"], loc="outside lower right", fontsize=7,
               frameon=False)
    save_png(fig, out, OVERVIEW)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.overview", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "overview.png")
    parser.add_argument("--case-study", type=Path, nargs="+", default=CASE_STUDY_DEFAULT,
                        help="case-study results folders, in order of preference")
    opts = parser.parse_args(argv)
    draw(opts.case_study, opts.out)
    print(f"wrote {opts.out}")


if __name__ == "__main__":
    main()
