"""The case study's figures (PNG): the evaluation states over training, one panel per run (the paper's Figures 4
and 5), the value curves (Figures 3 and 6), the evaluation returns (Figure 7), and ours beside the authors' runs."""

from __future__ import annotations

from itertools import product
from pathlib import Path

import numpy as np
from matplotlib.colors import PowerNorm
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import FuncFormatter

from envs import GLOBAL_MAXIMUM, LOCAL_MAXIMUM, multinorm_reward
from experiments.case_study.run import AGENTS, SCHEMES
from experiments.case_study.runs import (
    ARRIVAL_FRACTION,
    LABELS,
    LOCAL_BAND,
    arrival_step,
    common_steps,
    complete,
    fraction_near_maximum,
    value_at,
)
from experiments.shared.figures import CASE_STUDY, STEP_FORMAT, panel_grid, plt, save_png, shared_legend, short_step

COLOURS = {"td3": "tab:orange", "alh-g": "tab:blue", "alh-a": "tab:green", "sac": "tab:red", "sac-alh-g": "tab:purple",
           "sac-alh-a": "tab:olive", "td3-scaled": "saddlebrown", "alh-g-scaled": "navy", "alh-a-scaled": "darkgreen",
           "sac-raw": "darkred", "sac-alh-g-raw": "indigo", "sac-alh-a-raw": "darkolivegreen",
           "alh-g-no-localization-no-adaptation": "tab:cyan", "alh-g-no-localization-no-adaptation-scaled": "teal",
           "alh-a-no-adaptation": "tab:pink", "alh-a-no-adaptation-scaled": "mediumvioletred",
           "alh-g-scaled-m-raw": "tab:gray", "alh-a-scaled-m-raw": "black", "alh-a-m-scaled": "tab:brown"}
STATE_BINS = np.linspace(0, 600, 61)
MAX_COLUMNS = 100  # evaluations per state-figure panel; more are pooled (a 2M-step run has 400)


def state_histogram(states_by_step: dict) -> np.ndarray:
    """(state bins, evaluation steps): the fraction of each evaluation's states in each bin, so that
    every column sums to 1 whatever the episodes' lengths."""
    hist = np.stack([np.histogram(states_by_step[s], bins=STATE_BINS)[0] for s in sorted(states_by_step)], axis=1)
    return hist / np.maximum(hist.sum(axis=0, keepdims=True), 1)


def pool_evaluations(states_by_step: dict[int, np.ndarray], max_columns: int = MAX_COLUMNS) -> dict:
    """{mean step of a run of consecutive evaluations: their states pooled}, at most ``max_columns`` of them.

    A panel is about 250 pixels wide: 400 one-evaluation columns would blur into noise and bloat the PNG."""
    steps = sorted(states_by_step)
    chunks = np.array_split(steps, min(len(steps), max_columns))
    return {float(np.mean(c)): np.concatenate([states_by_step[s] for s in c]) for c in chunks}


def step_edges(steps: list[float]) -> np.ndarray:
    """Cell edges halfway between evaluation steps, so each evaluation's column is centred on its step."""
    steps = np.asarray(steps, dtype=float)
    if len(steps) == 1:
        return np.array([steps[0] / 2, steps[0] * 1.5])
    mid = (steps[1:] + steps[:-1]) / 2
    return np.concatenate([[2 * steps[0] - mid[0]], mid, [2 * steps[-1] - mid[-1]]])


def draw_run_states(ax, run, norm):
    """One run's panel: its evaluation state histogram over steps, 480 dotted, arrival step dashed."""
    pooled = pool_evaluations(run["states"])
    mesh = ax.pcolormesh(step_edges(sorted(pooled)), STATE_BINS, state_histogram(pooled), norm=norm, cmap="viridis",
                         shading="flat", rasterized=True)
    ax.axhline(GLOBAL_MAXIMUM, color="white", linestyle=":", linewidth=0.7)
    arrival = arrival_step(run["near"])
    if arrival is not None:
        ax.axvline(arrival, color="red", linestyle="--", linewidth=1.0)
    ax.text(0.02, 0.93, "never" if arrival is None else f"arrives {short_step(arrival)}", transform=ax.transAxes,
            va="top", fontsize=7, color="white", bbox={"facecolor": "black", "alpha": 0.5, "pad": 1, "linewidth": 0})
    return mesh


def plot_state_distributions(runs, scheme, path: Path, gamma=0.25):
    """The paper's Figures 4 and 5 drawn per run (rows seeds, columns agents): pooling seeds, as the paper
    did, would blur "3 seeds of 10 went to 480 at 40k" into a faint band; per run, which seeds got there
    and when is read off directly. ``gamma``: the paper's "exponentially scaled" colours, so rare states
    stay visible."""
    agents = [a for a in AGENTS if (a, scheme) in runs]
    by_run = {(agent, r["seed"]): r for agent in agents for r in runs[(agent, scheme)]}
    seeds = sorted({seed for _, seed in by_run})
    # six agents get narrower panels, not a wider figure than the others
    width, height = min(CASE_STUDY.width, 1.5 + 2.5 * len(agents)), 1.4 + 0.9 * len(seeds)
    fig, axes = plt.subplots(len(seeds), len(agents), figsize=(width, height), sharex=True, sharey=True,
                             squeeze=False, layout="constrained")
    norm = PowerNorm(gamma, vmin=0, vmax=1)
    for (row, seed), (col, agent) in product(enumerate(seeds), enumerate(agents)):
        ax = axes[row][col]
        if (agent, seed) in by_run:
            mesh = draw_run_states(ax, by_run[(agent, seed)], norm)
        else:
            ax.text(0.5, 0.5, "no finished run", transform=ax.transAxes, ha="center", va="center", fontsize=7)
        if row == 0:
            ax.set_title(LABELS[agent], fontsize=9)
        if col == 0:
            ax.set_ylabel(f"seed {seed}", fontsize=8)
    axes[0][0].set_yticks([0, 240, 480, 600])
    axes[0][0].xaxis.set_major_formatter(STEP_FORMAT)
    for ax in axes.flat:
        ax.tick_params(labelsize=7)
    # at most 4 inches long and at the top: 30 seeds' panels are 28 inches tall
    colour_bar = fig.colorbar(mesh, ax=axes, shrink=min(1.0, 4.0 / height), anchor=(0.0, 1.0), aspect=20, pad=0.01,
                              ticks=[0, 0.01, 0.1, 0.5, 1])
    colour_bar.set_label("fraction of states per bin", fontsize=8)
    colour_bar.ax.tick_params(labelsize=7)
    fig.supxlabel("training step", fontsize=8)
    fig.supylabel("evaluation state s (dotted: 480)", fontsize=8)
    fig.suptitle(f"Evaluation states over training, {scheme} scheme: one panel per run", fontsize=10)
    save_png(fig, path, CASE_STUDY)


def scheme_agent_grid(runs, title):
    """A figure of one panel per scheme and agent with finished runs, shared axes, and its
    [(axes, agent, scheme, seeds)]: one agent's spread per panel stays readable at 10 seeds, where three
    overlapping bands in one panel would not. A scheme takes one row of at most three agents, or more rows
    for more agents (SAC's beside TD3's), so that the figure keeps its width; an agent without runs under a
    scheme gets no panel there."""
    blocks = [(s, [a for a in AGENTS if (a, s) in runs]) for s in SCHEMES]
    blocks = [(scheme, agents) for scheme, agents in blocks if agents]
    cols = max(panel_grid(len(agents))[1] for _, agents in blocks)
    first_row, rows = [], 0  # each block's first row, and the rows of all blocks
    for _, agents in blocks:
        first_row.append(rows)
        rows += -(-len(agents) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(CASE_STUDY.width, 1.2 + 2.3 * rows),
                             sharex=True, sharey=True, squeeze=False, layout="constrained")
    fig.suptitle(title, fontsize=10)
    used = set()
    groups = []
    for (scheme, agents), row in zip(blocks, first_row, strict=True):
        for i, agent in enumerate(agents):
            ax, seeds = axes[row + i // cols][i % cols], runs[(agent, scheme)]
            used.add((row + i // cols, i % cols))
            ax.set_title(f"{LABELS[agent]}, {scheme} ({len(seeds)} seeds)", fontsize=8)
            ax.tick_params(labelsize=7)
            groups.append((ax, agent, scheme, seeds))
    for r, c in product(range(rows), range(cols)):  # the blocks' spare panels
        if (r, c) not in used:
            axes[r][c].axis("off")
    return fig, groups


def plot_value_curves(runs, path: Path, step: int, authors=None):
    """The paper's Figures 3 and 6 at one evaluation step: each group's mean value curve and IQR over the
    seeds that have a curve there, the authors' mean curve at the same step dashed when they have one."""
    fig, groups = scheme_agent_grid(runs, f"Critic value at step {step}, min-max normalised")
    drawn_theirs = False
    for ax, agent, scheme, seeds in groups:
        grid = seeds[0]["value_grid"]
        reward = multinorm_reward(grid)
        ax.plot(grid, (reward - reward.min()) / (reward.max() - reward.min()), color="gray", linestyle=":")
        curves = [r["values"][step] for r in seeds if step in r["values"]]
        if curves:
            curves = np.stack(curves)
            low, high = np.percentile(curves, [25, 75], axis=0)
            for curve in curves:  # every seed's own curve, thin: where single seeds peak shows through the mean
                ax.plot(grid, curve, color=COLOURS[agent], linewidth=0.4, alpha=0.3)
            ax.plot(grid, curves.mean(axis=0), color=COLOURS[agent])
            ax.fill_between(grid, low, high, color=COLOURS[agent], alpha=0.25, linewidth=0)
        theirs = [r["values"][step] for r in (authors or {}).get((agent, scheme), []) if step in r["values"]]
        if theirs:
            ax.plot(authors[(agent, scheme)][0]["value_grid"], np.mean(theirs, axis=0), color="black",
                    linestyle="--", linewidth=0.9)
            drawn_theirs = True
        # the seeds that have a curve at this step, which older runs (a curve at their last step only) may not
        counts = f"{len(curves)} seeds" + (f", authors {len(theirs)}" if theirs else "")
        ax.set_title(f"{LABELS[agent]}, {scheme} ({counts})", fontsize=8)
    # one key for all panels, in grey: each panel draws the same elements in its agent's colour
    key = [Line2D([], [], color="dimgray", label="mean over seeds"),
           Line2D([], [], color="dimgray", linewidth=0.4, label="each seed"),
           Patch(color="dimgray", alpha=0.25, linewidth=0, label="25th-75th percentile"),
           Line2D([], [], color="gray", linestyle=":", label="true reward, normalised")]
    if drawn_theirs:
        key.append(Line2D([], [], color="black", linestyle="--", linewidth=0.9, label="the authors' runs, mean"))
    fig.legend(handles=key, loc="outside lower center", ncols=len(key), fontsize=8, frameon=False)
    fig.supylabel("normalised value", fontsize=8)
    for ax, *_ in groups:  # not fig.supxlabel, which constrained layout puts on top of the legend below
        if ax.get_subplotspec().is_last_row():
            ax.set_xlabel("state s'", fontsize=8)
    save_png(fig, path, CASE_STUDY)


def symlog_returns(ax) -> None:
    """A symlog return axis: returns near 0 stay linear, the warm-up's large losses shrink; ticks at plain numbers,
    which symlog's own ticks (0 and powers of ten) are too few for."""
    ax.set_yscale("symlog", linthresh=10, linscale=2)
    low, high = ax.get_ylim()
    ax.set_yticks([t for t in (-1000, -300, -100, -30, -10, -5, -2, 0, 2, 5, 10) if low <= t <= high])
    ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))


def plot_authors_curves(runs, authors, path: Path):
    """Mean near-480 fraction and mean return over the authors' 2M steps, theirs dashed, ours solid over our
    budget, one panel per scheme and measure; log-scaled steps so that our 50k-100k stays readable."""
    schemes = [s for s in SCHEMES if any((a, s) in runs for a in AGENTS)]
    fig, axes = plt.subplots(2, len(schemes), figsize=(CASE_STUDY.width, 6.5), sharex=True, squeeze=False,
                             layout="constrained")
    for col, scheme in enumerate(schemes):
        for agent in AGENTS:
            for source, group, style in (("ours", runs, "-"), ("authors", authors, "--")):
                seeds = complete(group.get((agent, scheme), []))
                if not seeds:
                    continue
                steps = [s for s in common_steps(seeds) if s > 0]
                near = np.mean([[r["near"][s] for s in steps] for r in seeds], axis=0)
                returns = np.nanmean([[value_at(r, s, "returns") for s in steps] for r in seeds], axis=0)
                label = f"{LABELS[agent]}, {source} ({len(seeds)})"
                axes[0][col].plot(steps, near, style, color=COLOURS[agent], linewidth=1, label=label)
                axes[1][col].plot(steps, returns, style, color=COLOURS[agent], linewidth=1)
        axes[0][col].set_title(f"{scheme} scheme", fontsize=9)
    axes[0][0].set_ylabel("fraction of evaluation states near 480", fontsize=8)
    axes[1][0].set_ylabel("mean evaluation return", fontsize=8)
    for ax in axes.flat:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(STEP_FORMAT)
        ax.tick_params(labelsize=7)
    for ax in axes[1]:
        symlog_returns(ax)
    fig.supxlabel("training step (log scale)", fontsize=8)
    shared_legend(fig, loc="outside right upper", title="(n): seeds")
    fig.suptitle("Ours (solid) and the authors' runs (dashed): means over seeds", fontsize=10)
    save_png(fig, path, CASE_STUDY)


def plot_eval_returns(runs, path: Path):
    """The paper's Figure 7, one panel per scheme and agent: the mean evaluation return and its min-max over the
    seeds that reached their budget, on a symlog axis."""
    fig, groups = scheme_agent_grid(runs, "Evaluation return: mean and min-max over seeds")
    for ax, agent, _, seeds in groups:
        seeds = complete(seeds)  # a run that stopped has no evaluation after its stop
        steps = common_steps(seeds)
        returns = np.stack([r["returns"][np.searchsorted(r["steps"], steps)] for r in seeds])
        ax.plot(steps, returns.mean(axis=0), color=COLOURS[agent])
        ax.fill_between(steps, returns.min(axis=0), returns.max(axis=0), color=COLOURS[agent], alpha=0.25,
                        linewidth=0)
    ax = groups[0][0]
    symlog_returns(ax)  # the panels share their axes
    ax.xaxis.set_major_formatter(STEP_FORMAT)
    fig.supxlabel("training step", fontsize=8)
    fig.supylabel("mean evaluation return (symlog scale)", fontsize=8)
    save_png(fig, path, CASE_STUDY)



OUTCOME_COLOURS = {"at 480": "tab:green", "mostly at 240": "tab:red", "elsewhere": "tab:gray"}


def outcome(run, step: int) -> str:
    """Where a run's evaluation at ``step`` mostly is: "at 480", "mostly at 240" or "elsewhere"."""
    if fraction_near_maximum(run["states"][step]) >= ARRIVAL_FRACTION:
        return "at 480"
    return "mostly at 240" if fraction_near_maximum(run["states"][step], LOCAL_BAND) >= ARRIVAL_FRACTION \
        else "elsewhere"


def plot_actions(runs, path: Path, step: int, scheme: str = "non-bias") -> bool:
    """Where each agent's policy pushes from each state at ``step``: every evaluation action against the state it
    was chosen in (saved, or the state's change s' - s for runs from before actions were saved, marked in the
    panel's title), coloured by where the run's evaluation mostly is, with the
    agent's median value curve on a second axis. Returns False (no figure) where no run saved actions."""
    agents = [a for a in AGENTS if (a, scheme) in runs
              and any(step in r.get("state_actions", {}) for r in runs[(a, scheme)])]
    if not agents:
        return False
    rows, cols = panel_grid(len(agents), max_columns=3)
    fig, axes = plt.subplots(rows, cols, figsize=(CASE_STUDY.width, 1.2 + 2.4 * rows), sharex=True, sharey=True,
                             squeeze=False, layout="constrained")
    fig.suptitle(f"Evaluation actions against the state at step {step} ({scheme}), and the median value curve",
                 fontsize=10)
    for ax, agent in zip(axes.flat, agents, strict=False):
        seeds = [r for r in complete(runs[(agent, scheme)]) if step in r.get("state_actions", {})]
        counts = dict.fromkeys(OUTCOME_COLOURS, 0)
        for run in seeds:
            states, actions = run["state_actions"][step]
            where = outcome(run, step)
            counts[where] += 1
            ax.scatter(states, actions, s=1, alpha=0.08, color=OUTCOME_COLOURS[where], linewidths=0, rasterized=True)
        for x in (LOCAL_MAXIMUM, GLOBAL_MAXIMUM):
            ax.axvline(x, color="black", linewidth=0.6, linestyle=":")
        ax.axhline(0, color="black", linewidth=0.5)
        curves = [r["values"][step] for r in seeds if step in r["values"]]
        if curves:
            value_ax = ax.twinx()
            value_ax.plot(seeds[0]["value_grid"], np.median(curves, axis=0), color="black", linewidth=1.0)
            value_ax.set_ylim(-0.05, 1.05)
            value_ax.set_yticks([])
        tally = ", ".join(f"{n} {w}" for w, n in counts.items() if n)
        recovered = sum(not run.get("actions_saved", True) for run in seeds)
        note = "" if not recovered else " (actions: s' - s)" if recovered == len(seeds) else f" ({recovered}: s' - s)"
        ax.set_title(f"{LABELS[agent]}{note}\n{tally}", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.flat[len(agents):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("state s", fontsize=8)
    for ax in axes[:, 0]:
        ax.set_ylabel("action", fontsize=8)
    key = [Line2D([], [], marker="o", linestyle="", color=c, label=f"a run {w}") for w, c in OUTCOME_COLOURS.items()]
    key.append(Line2D([], [], color="black", linewidth=1.0, label="median value curve (normalised)"))
    fig.legend(handles=key, loc="outside lower center", ncols=len(key), fontsize=8, frameon=False)
    save_png(fig, path, CASE_STUDY)
    return True


def draw_figures(runs, out: Path, value_step: int, authors=None) -> None:
    """Every figure of the report into ``out``: a state figure per scheme, the value curves at ``value_step``, the
    evaluation returns and, with ``authors`` (authors_runs.case_study_runs()), ours beside theirs."""
    for scheme in SCHEMES:
        if any((a, scheme) in runs for a in AGENTS):
            plot_state_distributions(runs, scheme, out / f"state_distribution_{scheme}.png")
    plot_value_curves(runs, out / "value_curves.png", value_step, authors)
    plot_eval_returns(runs, out / "eval_returns.png")
    plot_actions(runs, out / "actions_non-bias.png", value_step)
    if authors:
        plot_authors_curves(runs, authors, out / "authors_curves.png")
