"""Figures (PNG) and a markdown table from the case-study results of experiments/case_study.py.

    python experiments/plot_case_study.py [--results experiments/results/case_study] [--out DIR]

Writes into --out (default: <results>/figures):
  state_distribution_non-bias.png, state_distribution_bias.png  (the paper's Figures 4 and 5)
  value_curves.png                                               (Figures 3 and 6)
  eval_returns.png                                               (Figure 7)
  results.md                                                     (return and time near s = 480)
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from envs import GLOBAL_MAXIMUM, multinorm_reward  # noqa: E402
from experiments.case_study import AGENTS, DEFAULT_RESULTS, SCHEMES  # noqa: E402

LABELS = {"td3": "TD3", "alh-g": "ALH-g", "alh-a": "ALH-a"}
COLOURS = {"td3": "tab:orange", "alh-g": "tab:blue", "alh-a": "tab:green"}
NEAR = 30.0  # "near the global maximum": |s - 480| <= 30
STATE_BINS = np.linspace(0, 600, 61)
FOLDER = re.compile(r"^(?P<agent>[\w-]+)__(?P<scheme>[\w-]+)__seed(?P<seed>\d+)$")


def read_eval_csv(path: Path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return np.array([int(r["step"]) for r in rows]), np.array([float(r["mean"]) for r in rows])


def read_eval_states(path: Path) -> dict[int, np.ndarray]:
    """{evaluation step: every state visited by that evaluation's episodes, flattened}."""
    per_step = defaultdict(list)
    with np.load(path) as data:
        for key in data.files:
            step = int(re.match(r"step(\d+)_episode\d+", key).group(1))
            per_step[step].append(data[key].reshape(-1))
    return {step: np.concatenate(parts) for step, parts in sorted(per_step.items())}


def load_results(results: Path):
    """{(agent, scheme): [per-seed dict(steps, returns, states, value)]} of the finished runs."""
    runs = defaultdict(list)
    for folder in sorted(results.iterdir()):
        match = FOLDER.match(folder.name)
        if not match or not (folder / "done.json").is_file():
            continue
        steps, returns = read_eval_csv(folder / "eval.csv")
        with np.load(folder / "value_curve.npz") as v:
            value = {"grid": v["grid"], "normalised": v["normalised"]}
        runs[(match["agent"], match["scheme"])].append(
            {"seed": int(match["seed"]), "steps": steps, "returns": returns,
             "states": read_eval_states(folder / "eval_states.npz"), "value": value})
    if not runs:
        raise SystemExit(f"plot_case_study.py: error: no finished runs in {results}; run experiments/case_study.py")
    return runs


def fraction_near_maximum(states: np.ndarray) -> float:
    return float(np.mean(np.abs(states - GLOBAL_MAXIMUM) <= NEAR))


def plot_state_distributions(runs, scheme, path: Path, gamma=0.25):
    agents = [a for a in AGENTS if (a, scheme) in runs]
    fig, axes = plt.subplots(1, len(agents), figsize=(4.2 * len(agents), 3.4), squeeze=False, sharey=True)
    for ax, agent in zip(axes[0], agents, strict=True):
        seeds = runs[(agent, scheme)]
        steps = sorted(seeds[0]["states"])
        hist = np.stack([np.histogram(np.concatenate([r["states"][s] for r in seeds if s in r["states"]]),
                                      bins=STATE_BINS)[0] for s in steps], axis=1).astype(float)
        hist /= np.maximum(hist.sum(axis=0, keepdims=True), 1)
        # frequency ** gamma: the paper's "exponentially scaled" colours, so rare states stay visible
        ax.imshow(hist ** gamma, origin="lower", aspect="auto", cmap="viridis",
                  extent=[steps[0], steps[-1], STATE_BINS[0], STATE_BINS[-1]])
        for peak, style in ((GLOBAL_MAXIMUM, "-"), (240.0, "--")):
            ax.axhline(peak, color="red", linestyle=style, linewidth=0.8)
        ax.set_title(f"{LABELS[agent]} ({len(seeds)} seeds)")
        ax.set_xlabel("training step")
    axes[0][0].set_ylabel("state (red: reward maxima 480, 240)")
    fig.suptitle(f"Evaluation state distribution, {scheme} scheme (colour: frequency^{gamma})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_value_curves(runs, path: Path):
    schemes = [s for s in SCHEMES if any((a, s) in runs for a in AGENTS)]
    fig, axes = plt.subplots(1, len(schemes), figsize=(6 * len(schemes), 3.6), squeeze=False)
    grid = next(iter(runs.values()))[0]["value"]["grid"]
    reward = multinorm_reward(grid)
    for ax, scheme in zip(axes[0], schemes, strict=True):
        ax.plot(grid, (reward - reward.min()) / (reward.max() - reward.min()), color="gray", linestyle=":",
                label="true reward (normalised)")
        for agent in AGENTS:
            if (agent, scheme) in runs:
                curves = np.stack([r["value"]["normalised"] for r in runs[(agent, scheme)]])
                ax.plot(grid, curves.mean(axis=0), color=COLOURS[agent], label=LABELS[agent])
        ax.set_title(f"{scheme} scheme: value at the end of training")
        ax.set_xlabel("state s'")
        ax.set_ylabel("min-max normalised value")
        ax.legend(fontsize=8)
    fig.text(0.5, 0.005, "ALH critics are given the h' left at the end of the last evaluation episode "
             "(as the authors did); mean over seeds.", ha="center", fontsize=8)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def curves(seeds):
    steps = seeds[0]["steps"]
    n = min(len(r["steps"]) for r in seeds)
    returns = np.stack([r["returns"][:n] for r in seeds])
    return steps[:n], returns.mean(axis=0), returns.std(axis=0)


def plot_eval_returns(runs, path: Path):
    schemes = [s for s in SCHEMES if any((a, s) in runs for a in AGENTS)]
    fig, axes = plt.subplots(1, len(schemes), figsize=(6 * len(schemes), 3.6), squeeze=False)
    for ax, scheme in zip(axes[0], schemes, strict=True):
        for agent in AGENTS:
            if (agent, scheme) in runs:
                steps, mean, std = curves(runs[(agent, scheme)])
                ax.plot(steps, mean, color=COLOURS[agent], label=LABELS[agent])
                ax.fill_between(steps, mean - std / 2, mean + std / 2, color=COLOURS[agent], alpha=0.2)
        ax.set_title(f"{scheme} scheme")
        ax.set_xlabel("training step")
        ax.set_ylabel("evaluation return (band: half a std over seeds)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def results_table(runs) -> str:
    all_steps = sorted(set.intersection(*[set(r["steps"].tolist()) for seeds in runs.values() for r in seeds]))
    picks = sorted({all_steps[int(round(q * (len(all_steps) - 1)))] for q in (0.25, 0.5, 1.0)})
    lines = ["| scheme | agent | seeds | " + " | ".join(f"return @ {s}" for s in picks) + " | "
             + " | ".join(f"near 480 @ {s}" for s in picks) + " |",
             "|---|---|---|" + "---|" * (2 * len(picks))]
    for scheme in SCHEMES:
        for agent in AGENTS:
            seeds = runs.get((agent, scheme))
            if not seeds:
                continue
            cells = []
            for step in picks:
                values = [r["returns"][list(r["steps"]).index(step)] for r in seeds]
                cells.append(f"{np.mean(values):.2f} ± {np.std(values):.2f}")
            for step in picks:
                values = [fraction_near_maximum(r["states"][step]) for r in seeds]
                cells.append(f"{np.mean(values):.2f} ± {np.std(values):.2f}")
            lines.append(f"| {scheme} | {LABELS[agent]} | {len(seeds)} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(f"'return': mean evaluation return (10 episodes from U(0, 600)), mean ± std over seeds. "
                 f"'near 480': fraction of evaluation steps with |s - 480| <= {NEAR:g}, mean ± std over seeds.")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, default=DEFAULT_RESULTS)
    parser.add_argument("--out", type=Path, default=None, help="default: <results>/figures")
    opts = parser.parse_args(argv)
    out = opts.out or opts.results / "figures"
    out.mkdir(parents=True, exist_ok=True)
    runs = load_results(opts.results)
    for scheme in SCHEMES:
        if any((a, scheme) in runs for a in AGENTS):
            plot_state_distributions(runs, scheme, out / f"state_distribution_{scheme}.png")
    plot_value_curves(runs, out / "value_curves.png")
    plot_eval_returns(runs, out / "eval_returns.png")
    (out / "results.md").write_text(results_table(runs))
    print(f"figures and results.md written to {out}")


if __name__ == "__main__":
    main()
