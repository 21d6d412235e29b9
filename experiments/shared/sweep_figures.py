"""The learning curves that both sweep reports draw (the paper's Figures 8 to 12): one panel per task, beside the
authors' runs where they have the task."""

from __future__ import annotations

from pathlib import Path

from experiments.shared.authors_runs import authors_task
from experiments.shared.figures import SWEEP, panel_grid, plt, save_png, shared_legend, step_ticks
from experiments.shared.stats import curve_matrix, mean_interval


def plot_curves(runs, variants: list[str], path: Path, title: str, xlabel: str = "training step",
                ylabel: str = "evaluation return", authors: dict | None = None) -> None:
    """One panel per task: each variant's seed mean and half a std (the paper's band); with ``authors``, their
    mean and its 95% interval over their seeds on the same task, dashed, up to our last step."""
    envs = [e for e in runs if any(v in runs[e] for v in variants)]
    rows, cols = panel_grid(len(envs))
    fig, axes = plt.subplots(rows, cols, figsize=(SWEEP.width, 1.3 + 2.6 * rows), squeeze=False,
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
        ax.xaxis.set_major_formatter(step_ticks())
        ax.tick_params(labelsize=8)
    for ax in list(axes.flat)[len(envs):]:
        ax.axis("off")
    drawn = [v for v in variants if any(v in runs[e] for e in envs)]
    key = "(n): seeds; band: half a std over seeds" + ("; hatched: the authors' 95% interval" if drawn_theirs else "")
    shared_legend(fig, ncols=min(4, len(drawn)), title=key)
    fig.suptitle(f"{title}; dashed: the authors' runs" if drawn_theirs else title, fontsize=10)
    save_png(fig, path, SWEEP)
