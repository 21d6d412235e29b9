"""Figures (PNG) and markdown tables from the case-study results of experiments/case_study.py.

    python experiments/plot_case_study.py [--results experiments/results/case_study] [--out DIR]

Reaching the global maximum s = 480 is an event of single seeds (some seeds of an agent find it,
others never do), so everything here is reported per seed first, then as a rate over seeds.

Writes into --out (default: <results>/figures):
  state_distribution_non-bias.png, state_distribution_bias.png  (the paper's Figures 4 and 5, one
                                                                 panel per run: rows seeds, columns agents)
  value_curves.png                                               (Figures 3 and 6: mean and IQR over seeds)
  eval_returns.png                                               (Figure 7: mean and min-max over seeds)
  results.md                                                     (arrival per seed, arrival rates, fixed-step
                                                                 table, time per run)
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from collections import defaultdict
from io import BytesIO
from itertools import product
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import PowerNorm  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402
from PIL import Image  # noqa: E402  (a dependency of matplotlib)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from envs import GLOBAL_MAXIMUM, multinorm_reward  # noqa: E402
from experiments.case_study import AGENTS, DEFAULT_RESULTS, SCHEMES  # noqa: E402

LABELS = {"td3": "TD3", "alh-g": "ALH-g", "alh-a": "ALH-a"}
COLOURS = {"td3": "tab:orange", "alh-g": "tab:blue", "alh-a": "tab:green"}
NEAR = 30.0  # "near the global maximum": |s - 480| <= 30
ARRIVAL_FRACTION = 0.5  # an evaluation "is at 480" when at least this fraction of its states is near 480
Z95 = 1.959964  # two-sided 95% standard normal quantile
STATE_BINS = np.linspace(0, 600, 61)
MAX_COLUMNS = 100  # evaluations per state-figure panel; more are pooled (a 2M-step run has 400)
SUMMARY_FRACTIONS = (0.5, 0.75, 1.0)  # fixed-step table: these fractions of the last common evaluation step
DPI = 100
FOLDER = re.compile(r"^(?P<agent>[\w-]+)__(?P<scheme>[\w-]+)__seed(?P<seed>\d+)$")
STEP_FORMAT = FuncFormatter(lambda x, _: f"{x / 1e6:g}M" if abs(x) >= 1e6 else f"{x / 1000:g}k")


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
    """{(agent, scheme): [per-seed dict(seed, steps, returns, states, value)], seeds ascending} of the
    finished runs (done.json is written last, so a folder without it is still running)."""
    runs = defaultdict(list)
    for folder in sorted(results.iterdir()):
        match = FOLDER.match(folder.name)
        if not match or not (folder / "done.json").is_file():
            continue
        steps, returns = read_eval_csv(folder / "eval.csv")
        with np.load(folder / "value_curve.npz") as v:
            value = {"grid": v["grid"], "normalised": v["normalised"]}
        done = json.loads((folder / "done.json").read_text())
        runs[(match["agent"], match["scheme"])].append(
            {"seed": int(match["seed"]), "steps": steps, "returns": returns,
             "states": read_eval_states(folder / "eval_states.npz"), "value": value,
             "wall_s": None if done.get("resumed") else done.get("wall_s")})
    if not runs:
        raise SystemExit(f"plot_case_study.py: error: no finished runs in {results}; run experiments/case_study.py")
    return {key: sorted(seeds, key=lambda r: r["seed"]) for key, seeds in runs.items()}


def fraction_near_maximum(states: np.ndarray, near: float = NEAR) -> float:
    return float(np.mean(np.abs(states - GLOBAL_MAXIMUM) <= near))


def arrival_step(states_by_step: dict[int, np.ndarray], threshold: float = ARRIVAL_FRACTION,
                 near: float = NEAR) -> int | None:
    """The first evaluation step at which at least ``threshold`` of all the evaluation's states lie
    within ``near`` of s = 480, or None if no evaluation gets there.

    Pooling the states of all episodes of one evaluation (starts drawn from U(0, 600)) makes this
    "the policy goes to 480 from most of the state space", not "one lucky episode passed by"."""
    for step in sorted(states_by_step):
        if fraction_near_maximum(states_by_step[step], near) >= threshold:
            return step
    return None


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion successes / n.

    Chosen over the normal (Wald) interval because with 10 seeds the counts 0 and n are likely,
    where Wald collapses to a zero-width interval; Wilson stays inside [0, 1] and is informative."""
    if n <= 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n and n > 0, got {successes} of {n}")
    p = successes / n
    denominator = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denominator
    half_width = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denominator
    return max(0.0, centre - half_width), min(1.0, centre + half_width)


def fisher_one_sided(successes: int, n: int, base_successes: int, base_n: int) -> float:
    """One-sided Fisher exact test that group A (successes of n) arrives more often than the baseline
    (base_successes of base_n): the probability, with arrivals shuffled at random over the pooled
    seeds, that A gets at least ``successes`` of them (hypergeometric tail).

    Written out with math.comb because it is four lines and scipy is not a dependency."""
    for k, m in ((successes, n), (base_successes, base_n)):
        if m <= 0 or not 0 <= k <= m:
            raise ValueError(f"need 0 <= successes <= n and n > 0, got {k} of {m}")
    pooled, total = successes + base_successes, n + base_n
    tail = sum(math.comb(pooled, k) * math.comb(total - pooled, n - k) for k in range(successes, min(pooled, n) + 1))
    return tail / math.comb(total, n)


def common_steps(seeds) -> list[int]:
    """The evaluation steps every given run has (runs of one grid share them; a mixed folder may not)."""
    return sorted(set.intersection(*[set(r["steps"].tolist()) for r in seeds]))


def summary_steps(steps: list[int], fractions=SUMMARY_FRACTIONS) -> list[int]:
    """The evaluation steps nearest to the given fractions of the last one, so that the fixed-step
    table follows the budget of the data (100k or the paper's 2M) instead of naming steps."""
    last = steps[-1]
    return sorted({min(steps, key=lambda s: abs(s - q * last)) for q in fractions})


def present(runs):
    """(scheme, agent) pairs with at least one finished run, in the paper's order."""
    return [(scheme, agent) for scheme in SCHEMES for agent in AGENTS if (agent, scheme) in runs]


def mean_std(values) -> str:
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}"


def arrival_table(runs) -> str:
    seeds = sorted({r["seed"] for group in runs.values() for r in group})
    lines = ["| scheme | agent | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|---|---|" + "---|" * len(seeds)]
    for scheme, agent in present(runs):
        by_seed = {r["seed"]: arrival_step(r["states"]) for r in runs[(agent, scheme)]}
        cells = ["" if s not in by_seed else "never" if by_seed[s] is None else str(by_seed[s]) for s in seeds]
        lines.append(f"| {scheme} | {LABELS[agent]} | " + " | ".join(cells) + " |")
    lines += ["", f"Arrival step of each run: the first evaluation step at which at least "
              f"{ARRIVAL_FRACTION:g} of all states visited by that evaluation's episodes (starts from U(0, 600)) lie "
              f"within {NEAR:g} of s = 480. 'never': not within the run's budget; blank: run not finished."]
    return "\n".join(lines) + "\n"


def rates_table(runs) -> str:
    lines = ["| scheme | agent | seeds | last step | arrived | rate | 95% Wilson interval | p vs TD3 "
             "| median arrival step | at 480 at the last step |", "|---|---|---|---|---|---|---|---|---|---|"]
    arrived = {key: [a for a in (arrival_step(r["states"]) for r in seeds) if a is not None]
               for key, seeds in runs.items()}
    for scheme, agent in present(runs):
        seeds, arrivals = runs[(agent, scheme)], arrived[(agent, scheme)]
        staying = sum(fraction_near_maximum(r["states"][max(r["states"])]) >= ARRIVAL_FRACTION for r in seeds)
        low, high = wilson_interval(len(arrivals), len(seeds))
        base = ("td3", scheme)
        p = ("–" if agent == "td3" or base not in runs
             else f"{fisher_one_sided(len(arrivals), len(seeds), len(arrived[base]), len(runs[base])):.3f}")
        median = f"{np.median(arrivals):.0f}" if arrivals else "–"
        lines.append(f"| {scheme} | {LABELS[agent]} | {len(seeds)} | {common_steps(seeds)[-1]} | {len(arrivals)} "
                     f"| {len(arrivals) / len(seeds):.2f} | [{low:.2f}, {high:.2f}] | {p} | {median} | {staying} |")
    lines += ["", "'arrived': seeds with an arrival step (table above) within their budget; 'rate': arrived / seeds, "
              f"with its 95% Wilson score interval (z = {Z95}); 'p vs TD3': one-sided Fisher exact test that the "
              "agent arrives more often than TD3 under the same scheme (small: unlikely by chance); 'median arrival "
              "step': over the seeds that arrived only; 'at 480 at the last step': seeds whose last evaluation still "
              "meets the arrival criterion."]
    return "\n".join(lines) + "\n"


def fixed_step_table(runs) -> str:
    picks = summary_steps(common_steps([r for group in runs.values() for r in group]))
    lines = ["| scheme | agent | seeds | " + " | ".join(f"return @ {s}" for s in picks) + " | "
             + " | ".join(f"near 480 @ {s}" for s in picks) + " |",
             "|---|---|---|" + "---|" * (2 * len(picks))]
    for scheme, agent in present(runs):
        seeds = runs[(agent, scheme)]
        cells = [mean_std([r["returns"][r["steps"].tolist().index(step)] for r in seeds]) for step in picks]
        cells += [mean_std([fraction_near_maximum(r["states"][step]) for r in seeds]) for step in picks]
        lines.append(f"| {scheme} | {LABELS[agent]} | {len(seeds)} | " + " | ".join(cells) + " |")
    lines += ["", "'return': mean evaluation return (10 episodes from U(0, 600)); 'near 480': fraction of "
              f"evaluation states with |s - 480| <= {NEAR:g}; both mean ± std over seeds, at the evaluation steps "
              f"nearest to {', '.join(f'{q:g}' for q in SUMMARY_FRACTIONS)} of the last step all runs share."]
    return "\n".join(lines) + "\n"


def time_table(runs) -> str:
    """Wall time per run from done.json; a run finished by a resumed invocation has only its last
    part timed, so it is left out of the times (counted in 'resumed')."""
    lines = ["| scheme | agent | runs | resumed | median wall time (s) | min–max (s) | sum (CPU-min) |",
             "|---|---|---|---|---|---|---|"]
    for scheme, agent in present(runs):
        seeds = runs[(agent, scheme)]
        walls = [r["wall_s"] for r in seeds if r["wall_s"] is not None]
        cells = ([f"{np.median(walls):.0f}", f"{min(walls):.0f}–{max(walls):.0f}", f"{sum(walls) / 60:.1f}"]
                 if walls else ["–", "–", "–"])
        counts = f"{len(seeds)} | {len(seeds) - len(walls)}"
        lines.append(f"| {scheme} | {LABELS[agent]} | {counts} | " + " | ".join(cells) + " |")
    lines += ["", "Wall time of each run's process as experiments/case_study.py measured it (done.json), on the "
              "machine that ran it, with the runner's --jobs runs at a time; 'resumed': runs finished by an invocation "
              "that resumed a checkpoint, whose time covers only that part and is left out."]
    return "\n".join(lines) + "\n"


def results_markdown(runs) -> str:
    return "\n".join(["## Arrival at s = 480, per seed", "", arrival_table(runs),
                      "## Arrival rate over seeds", "", rates_table(runs),
                      "## Return and time near s = 480 at fixed steps", "", fixed_step_table(runs),
                      "## Time per run", "", time_table(runs)])


def save_png(fig, path: Path) -> None:
    """Save at DPI with a 256-colour palette: the per-seed state panels (30 of them, up to 100 noisy
    columns each) take 2-3 times fewer bytes so, and viridis with a few line colours loses nothing visible."""
    buffer = BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI)
    plt.close(fig)
    Image.open(buffer).convert("RGB").quantize(256).save(path, optimize=True)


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
    arrival = arrival_step(run["states"])
    if arrival is not None:
        ax.axvline(arrival, color="red", linestyle="--", linewidth=1.0)
    ax.text(0.02, 0.93, "never" if arrival is None else f"arrives {STEP_FORMAT(arrival)}", transform=ax.transAxes,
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
    fig, axes = plt.subplots(len(seeds), len(agents), figsize=(1.0 + 2.5 * len(AGENTS), 1.8 + 0.9 * len(seeds)),
                             sharex=True, sharey=True, squeeze=False, layout="constrained")
    norm = PowerNorm(gamma, vmin=0, vmax=1)
    for (row, seed), (col, agent) in product(enumerate(seeds), enumerate(agents)):
        ax = axes[row][col]
        if (agent, seed) in by_run:
            mesh = draw_run_states(ax, by_run[(agent, seed)], norm)
        else:
            ax.text(0.5, 0.5, "not finished", transform=ax.transAxes, ha="center", va="center", fontsize=7)
        if row == 0:
            ax.set_title(LABELS[agent], fontsize=9)
        if col == 0:
            ax.set_ylabel(f"seed {seed}", fontsize=8)
    axes[0][0].set_yticks([0, 240, 480, 600])
    axes[0][0].xaxis.set_major_formatter(STEP_FORMAT)
    for ax in axes.flat:
        ax.tick_params(labelsize=7)
    colour_bar = fig.colorbar(mesh, ax=axes, shrink=0.8, aspect=40, pad=0.01, ticks=[0, 0.01, 0.1, 0.5, 1])
    colour_bar.set_label("fraction of states per bin", fontsize=8)
    fig.supxlabel("training step", fontsize=8)
    fig.supylabel("evaluation state s (dotted: 480)", fontsize=8)
    fig.suptitle(f"{scheme} scheme: evaluation states over training, one panel per run\ncolour: fraction of the "
                 f"evaluation's states per 10-wide bin (scale ^{gamma}); red dashed: arrival (>= {ARRIVAL_FRACTION:g} "
                 f"of the states within {NEAR:g} of 480)", fontsize=8)
    save_png(fig, path)


def scheme_agent_grid(runs, title):
    """A figure of rows schemes, columns agents, shared axes, and its [(axes, agent, seeds)] of the groups
    with finished runs: one agent's spread per panel stays readable at 10 seeds, where three
    overlapping bands in one panel would not."""
    schemes = [s for s in SCHEMES if any((a, s) in runs for a in AGENTS)]
    agents = [a for a in AGENTS if any((a, s) in runs for s in SCHEMES)]
    fig, axes = plt.subplots(len(schemes), len(agents), figsize=(1.0 + 3.0 * len(agents), 0.8 + 2.3 * len(schemes)),
                             sharex=True, sharey=True, squeeze=False, layout="constrained")
    fig.suptitle(title, fontsize=9)
    groups = []
    for (row, scheme), (col, agent) in product(enumerate(schemes), enumerate(agents)):
        ax, seeds = axes[row][col], runs.get((agent, scheme), [])
        ax.set_title(f"{LABELS[agent]}, {scheme} ({len(seeds)} seeds)", fontsize=8)
        ax.tick_params(labelsize=7)
        if seeds:
            groups.append((ax, agent, seeds))
    return fig, groups


def plot_value_curves(runs, path: Path):
    fig, groups = scheme_agent_grid(runs, "Critic value at the end of training (min-max normalised)\nline: mean, band: "
                                    "25th-75th percentile over seeds; dotted: true reward")
    for ax, agent, seeds in groups:
        grid = seeds[0]["value"]["grid"]
        reward = multinorm_reward(grid)
        ax.plot(grid, (reward - reward.min()) / (reward.max() - reward.min()), color="gray", linestyle=":")
        curves = np.stack([r["value"]["normalised"] for r in seeds])
        low, high = np.percentile(curves, [25, 75], axis=0)
        ax.plot(grid, curves.mean(axis=0), color=COLOURS[agent])
        ax.fill_between(grid, low, high, color=COLOURS[agent], alpha=0.25, linewidth=0)
    fig.supylabel("normalised value", fontsize=8)
    fig.supxlabel("state s'\nALH critics are given the h' left at the end of the last evaluation episode "
                  "(as the authors did)", fontsize=8)
    save_png(fig, path)


def plot_eval_returns(runs, path: Path):
    fig, groups = scheme_agent_grid(runs, "Evaluation return (10 episodes from U(0, 600))\nline: mean, band: min-max "
                                    "over seeds; y symlog, linear in [-10, 10]")
    for ax, agent, seeds in groups:
        steps = common_steps(seeds)
        returns = np.stack([r["returns"][np.searchsorted(r["steps"], steps)] for r in seeds])
        ax.plot(steps, returns.mean(axis=0), color=COLOURS[agent])
        ax.fill_between(steps, returns.min(axis=0), returns.max(axis=0), color=COLOURS[agent], alpha=0.25,
                        linewidth=0)
    ax = groups[0][0]
    ax.set_yscale("symlog", linthresh=10, linscale=2)  # returns near 0 stay linear, the warm-up's large losses shrink
    low, high = ax.get_ylim()
    ax.set_yticks([t for t in (-1000, -300, -100, -30, -10, -5, -2, 0, 2, 5, 10) if low <= t <= high])
    ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
    ax.xaxis.set_major_formatter(STEP_FORMAT)
    fig.supxlabel("training step", fontsize=8)
    fig.supylabel("mean evaluation return", fontsize=8)
    save_png(fig, path)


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
    (out / "results.md").write_text(results_markdown(runs))
    print(f"figures and results.md written to {out}")


if __name__ == "__main__":
    main()
