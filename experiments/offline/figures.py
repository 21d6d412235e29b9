"""The offline report's own figure: our learning curves beside the authors' D4RL runs, on a log scale of gradient
steps (the curves of Figures 11 and 12 are shared.sweep_figures')."""

from __future__ import annotations

from pathlib import Path

from experiments.offline.grid import authors_dataset
from experiments.shared.figures import SWEEP, panel_grid, plt, save_png, shared_legend
from experiments.shared.stats import curve_matrix


def plot_offline_beside_authors(runs, authors, methods: list[str], path: Path, label=str) -> None:
    """Per dataset of ours with a D4RL counterpart: our curves (solid) and the authors' (dashed) over gradient
    steps on a log scale, so that our short budget and their 1M steps are both readable; ``label``: a method's
    name in the legend."""
    pairs = [(d, authors_dataset(d, authors)) for d in runs if authors_dataset(d, authors)]
    if not pairs:
        return
    rows, cols = panel_grid(len(pairs))
    fig, axes = plt.subplots(rows, cols, figsize=(SWEEP.width, 1.5 + 2.6 * rows), squeeze=False,
                             layout="constrained")
    for ax, (dataset, theirs) in zip(axes.flat, pairs, strict=False):  # the grid may have spare axes
        for i, method in enumerate(methods):
            for group, style, who in ((runs[dataset], "-", "ours"), (authors[theirs], "--", "authors")):
                if method in group:
                    steps, matrix = curve_matrix(group[method])
                    keep = steps > 0
                    ax.plot(steps[keep], matrix.mean(axis=0)[keep], style, color=f"C{i}", linewidth=1,
                            label=f"{label(method)}, {who} ({len(matrix)})")
        ax.set_xscale("log")
        ax.set_title(f"{dataset}\nbeside {theirs}", fontsize=8)
        ax.set_xlabel("gradient step (log scale)", fontsize=8)
        ax.set_ylabel("normalised score", fontsize=8)
        ax.tick_params(labelsize=8)
    for ax in list(axes.flat)[len(pairs):]:
        ax.axis("off")
    shared_legend(fig, ncols=min(4, len(methods)), title="(n): seeds")
    fig.suptitle("Offline, means over seeds: ours (solid), the authors' on D4RL (dashed)", fontsize=10)
    save_png(fig, path, SWEEP)
