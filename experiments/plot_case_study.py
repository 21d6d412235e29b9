"""Figures (PNG) and markdown tables from the case-study results of experiments/case_study.py.

    python experiments/plot_case_study.py [--results experiments/results/case_study] [--out DIR]
    python experiments/plot_case_study.py --results experiments/results/case_study_sac \
        experiments/results/case_study_30seeds --seeds 10 --out experiments/results/case_study_sac/figures_beside_td3

Several --results folders make one report of all their runs (SAC's grid beside TD3's, say); an agent and
scheme present in two of them is an error, so no run is counted twice.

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
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402
from PIL import Image  # noqa: E402  (a dependency of matplotlib)
from scipy import stats  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from envs import GLOBAL_MAXIMUM, LOCAL_MAXIMUM, multinorm_reward  # noqa: E402
from experiments.aggregate import panel_grid, shared_legend  # noqa: E402
from experiments.authors_runs import CASE_STUDY_STEPS, SOURCE, case_study_runs  # noqa: E402
from experiments.case_study import (  # noqa: E402
    AGENTS,
    BASE_AGENTS,
    DEFAULT_RESULTS,
    SCHEMES,
    at_other_scale,
    input_scale,
    plain_agent,
)

LABELS = {"td3": "TD3", "alh-g": "ALH-g", "alh-a": "ALH-a", "sac": "SAC", "sac-alh-g": "SAC ALH-g",
          "sac-alh-a": "SAC ALH-a", "td3-scaled": "TD3 scaled", "alh-g-scaled": "ALH-g scaled",
          "alh-a-scaled": "ALH-a scaled", "sac-raw": "SAC raw", "sac-alh-g-raw": "SAC ALH-g raw",
          "sac-alh-a-raw": "SAC ALH-a raw"}
COLOURS = {"td3": "tab:orange", "alh-g": "tab:blue", "alh-a": "tab:green", "sac": "tab:red", "sac-alh-g": "tab:purple",
           "sac-alh-a": "tab:olive", "td3-scaled": "saddlebrown", "alh-g-scaled": "navy", "alh-a-scaled": "darkgreen",
           "sac-raw": "darkred", "sac-alh-g-raw": "indigo", "sac-alh-a-raw": "darkolivegreen"}
# "Near the global maximum": the band of the authors' state histograms (99 bins over [-10, 610]) whose bin
# centres lie within 30 of 480, i.e. s in [447.17, 509.80), so that our fractions and those of the authors'
# published runs mean the same thing.
AUTHORS_BIN_EDGES = np.linspace(-10.0, 610.0, 100)


def _authors_band(centre: float) -> tuple[float, float]:
    """The edges of the authors' histogram bins whose centres lie within 30 of ``centre``."""
    centres = (AUTHORS_BIN_EDGES[:-1] + AUTHORS_BIN_EDGES[1:]) / 2
    inside = np.flatnonzero(np.abs(centres - centre) <= 30.0)
    return float(AUTHORS_BIN_EDGES[inside[0]]), float(AUTHORS_BIN_EDGES[inside[-1] + 1])


NEAR_BAND = _authors_band(GLOBAL_MAXIMUM)
LOCAL_BAND = _authors_band(LOCAL_MAXIMUM)  # the same band around the local maximum
ARRIVAL_FRACTION = 0.5  # an evaluation "is at 480" when at least this fraction of its states is near 480
STATE_BINS = np.linspace(0, 600, 61)
MAX_COLUMNS = 100  # evaluations per state-figure panel; more are pooled (a 2M-step run has 400)
SUMMARY_FRACTIONS = (0.5, 0.75, 1.0)  # fixed-step table: these fractions of the last common evaluation step
VALUE_PEAK_STEPS = (50_000, 100_000)  # where the value-peak table compares ours with the authors' runs
DPI = 100
FIGURE_WIDTH = 9.0  # inches: 900 pixels at DPI, which every figure is drawn for
FOLDER = re.compile(r"^(?P<agent>[\w-]+)__(?P<scheme>[\w-]+)__seed(?P<seed>\d+)$")
STEP_FORMAT = FuncFormatter(lambda x, _: f"{x / 1e6:g}M" if abs(x) >= 1e6 else f"{x / 1000:g}k")


def read_eval_csv(path: Path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return np.array([int(r["step"]) for r in rows]), np.array([float(r["mean"]) for r in rows])


def read_eval_states(path: Path, what: str = "") -> dict[int, np.ndarray]:
    """{evaluation step: every state visited by that evaluation's episodes, flattened}; ``what`` = "actions" or
    "h_norms": the executed actions or the norms of h' instead (runs that saved them), or {} for a run without."""
    per_step = defaultdict(list)
    pattern = re.compile(r"step(\d+)_episode\d+" + (f"_{what}" if what else ""))
    with np.load(path) as data:
        for key in data.files:
            if match := pattern.fullmatch(key):
                per_step[int(match.group(1))].append(data[key].reshape(-1))
    return {step: np.concatenate(parts) for step, parts in sorted(per_step.items())}


def read_value_curves(folder: Path, last_step: int) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """(grid, {step: normalised value curve}): every evaluation's curve from value_curves.npz (runs with
    --save-value-curves), else the end-of-training curve of value_curve.npz at the run's last step."""
    if (folder / "value_curves.npz").is_file():
        with np.load(folder / "value_curves.npz") as v:
            return v["grid"], dict(zip(v["steps"].tolist(), v["normalised"], strict=True))
    with np.load(folder / "value_curve.npz") as v:
        return v["grid"], {last_step: v["normalised"]}


def load_results(results: Path):
    """{(agent, scheme): [per-seed dict]} of the finished runs (done.json is written last, so a folder without
    it is still running), seeds ascending. Each dict: seed, steps, returns, states ({step: states}), near
    ({step: fraction near 480}), values ({step: normalised value curve}), value_grid, value_peak ({step: s of
    the curve's maximum}), wall_s and stopped (the step of a stop on a non-finite loss, or None);
    experiments/authors_runs.py builds the same dicts from the authors' runs."""
    runs = defaultdict(list)
    for folder in sorted(results.iterdir()):
        match = FOLDER.match(folder.name)
        if not match or not (folder / "done.json").is_file():
            continue
        steps, returns = read_eval_csv(folder / "eval.csv")
        states = read_eval_states(folder / "eval_states.npz")
        grid, values = read_value_curves(folder, int(steps[-1]))
        done = json.loads((folder / "done.json").read_text())
        runs[(match["agent"], match["scheme"])].append(
            {"seed": int(match["seed"]), "steps": steps, "returns": returns, "states": states,
             "near": {step: fraction_near_maximum(x) for step, x in states.items()}, "values": values,
             "value_grid": grid, "value_peak": {step: float(grid[np.argmax(v)]) for step, v in values.items()},
             "wall_s": None if done.get("resumed") else done.get("wall_s"),
             "stopped": done["stopped"]["step"] if done.get("stopped") else None})
    if not runs:
        raise SystemExit(f"plot_case_study.py: error: no finished runs in {results}; run experiments/case_study.py")
    return {key: sorted(seeds, key=lambda r: r["seed"]) for key, seeds in runs.items()}


def in_band(states: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    """Which ``states`` lie in ``band`` (lower edge included, upper excluded, as a histogram bin)."""
    return (states >= band[0]) & (states < band[1])


def fraction_near_maximum(states: np.ndarray, band: tuple[float, float] = NEAR_BAND) -> float:
    """The fraction of ``states`` in ``band``."""
    return float(np.mean(in_band(states, band)))


def arrival_step(near_by_step: dict[int, float], threshold: float = ARRIVAL_FRACTION) -> int | None:
    """The first evaluation step at which at least ``threshold`` of all the evaluation's states lie near
    s = 480 (``near_by_step``: {step: that fraction}), or None if no evaluation gets there.

    Pooling the states of all episodes of one evaluation (starts drawn from U(0, 600)) makes this
    "the policy goes to 480 from most of the state space", not "one lucky episode passed by"."""
    for step in sorted(near_by_step):
        if near_by_step[step] >= threshold:
            return step
    return None


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """The 95% Wilson score interval (without continuity correction) of a binomial proportion successes / n.

    Chosen over the normal (Wald) interval because with 10 seeds the counts 0 and n are likely,
    where Wald collapses to a zero-width interval; Wilson stays inside [0, 1] and is informative."""
    ci = stats.binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    return ci.low, ci.high


def contingency_table(successes: int, n: int, other_successes: int, other_n: int) -> list[list[int]]:
    """Rows: the two groups; columns: seeds that arrived, seeds that did not (scipy rejects negative counts)."""
    return [[successes, n - successes], [other_successes, other_n - other_successes]]


def fisher_one_sided(successes: int, n: int, base_successes: int, base_n: int) -> float:
    """One-sided Fisher exact test that group A (successes of n) arrives more often than the baseline
    (base_successes of base_n): the probability that A gets at least ``successes`` of the pooled arrivals."""
    return stats.fisher_exact(contingency_table(successes, n, base_successes, base_n), alternative="greater").pvalue


def fisher_two_sided(successes: int, n: int, other_successes: int, other_n: int) -> float:
    """Two-sided Fisher exact test that two groups arrive at different rates: the probability of every split
    of the pooled arrivals that is no more likely than the observed one."""
    return stats.fisher_exact(contingency_table(successes, n, other_successes, other_n)).pvalue


def complete(seeds) -> list[dict]:
    """The runs that reached their budget: one that stopped on a non-finite loss has no evaluation after it."""
    return [r for r in seeds if r.get("stopped") is None]


def at_maximum_at_the_end(run) -> bool:
    """Whether a run's last evaluation still meets the arrival criterion (False for a run that stopped)."""
    return run.get("stopped") is None and run["near"][max(run["near"])] >= ARRIVAL_FRACTION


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


def budget(runs) -> int:
    """The last evaluation step every run of the folder that was not stopped has: the budget the comparisons use."""
    return common_steps(complete([r for group in runs.values() for r in group]))[-1]


def arrival_cell(arrival: int | None, limit: int | None = None, run: dict | None = None) -> str:
    """'never', the step, or the step in parentheses when it comes after ``limit`` (the authors' runs
    arriving after our budget); with ``run``: 'stopped at N' for a run that stopped on a non-finite loss, and
    the step starred when the run is no longer at 480 at its last evaluation."""
    if run is not None and run.get("stopped") is not None:
        return f"stopped at {run['stopped']}"
    if arrival is None:
        return "never"
    if limit is not None and arrival > limit:
        return f"({arrival})"
    return f"{arrival}*" if run is not None and not at_maximum_at_the_end(run) else str(arrival)


def arrival_table(runs, authors=None) -> str:
    """One row per scheme and agent, one column per seed; the authors' runs (their seeds 0 to 9 in the columns
    of our seeds 1 to 10) in a row of their own under ours."""
    seeds = sorted({r["seed"] for group in runs.values() for r in group})
    limit = budget(runs)
    lines = ["| scheme | agent | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|---|---|" + "---|" * len(seeds)]
    for scheme, agent in present(runs):
        by_seed = {r["seed"]: r for r in runs[(agent, scheme)]}
        cells = ["" if s not in by_seed else arrival_cell(arrival_step(by_seed[s]["near"]), run=by_seed[s])
                 for s in seeds]
        lines.append(f"| {scheme} | {LABELS[agent]} | " + " | ".join(cells) + " |")
        if authors and (agent, scheme) in authors:
            cells = [arrival_cell(arrival_step(r["near"]), limit) for r in authors[(agent, scheme)]]
            cells = (cells + [""] * len(seeds))[:len(seeds)]
            lines.append(f"| {scheme} | {LABELS[agent]} (authors) | " + " | ".join(cells) + " |")
    lines += ["", f"Arrival step of each run: the first evaluation step at which at least {ARRIVAL_FRACTION:g} of "
              f"all states visited by that evaluation's episodes (starts from U(0, 600)) lie near s = 480, in "
              f"[{NEAR_BAND[0]:.2f}, {NEAR_BAND[1]:.2f}) (the authors' histogram bins whose centres lie within 30 "
              "of 480); starred: no longer at 480 at the run's last evaluation. 'never': not within the run's "
              "budget; 'stopped at N': the run stopped on a non-finite loss at step N (counted as not arrived); "
              "blank: no finished run (not run, or still running)."]
    if authors:
        lines.append(f"Rows '(authors)': the authors' published runs ({SOURCE}), their seeds 0 to 9 in the columns "
                     f"of seeds 1 to 10, over their 2M steps; in parentheses: arrivals after our budget ({limit} "
                     "steps); 'never': not within 2M steps.")
    return "\n".join(lines) + "\n"


def arrivals_by(seeds, limit: int | None = None) -> list[int]:
    """The arrival steps of the runs that arrive (by ``limit``, when given); a run that stopped on a non-finite
    loss counts as not arrived."""
    steps = (arrival_step(r["near"]) for r in complete(seeds))
    return [a for a in steps if a is not None and (limit is None or a <= limit)]


def rates_table(runs) -> str:
    lines = ["| scheme | agent | seeds | last step | arrived | rate | 95% Wilson interval | p vs plain "
             "| p vs plain (two-sided) | median arrival step | at 480 at the last step |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    arrived = {key: arrivals_by(seeds) for key, seeds in runs.items()}
    for scheme, agent in present(runs):
        seeds, arrivals = runs[(agent, scheme)], arrived[(agent, scheme)]
        staying = sum(at_maximum_at_the_end(r) for r in seeds)
        stopped = len(seeds) - len(complete(seeds))
        low, high = wilson_interval(len(arrivals), len(seeds))
        base = (plain_agent(agent), scheme)
        counts = (len(arrivals), len(seeds), len(arrived[base]), len(runs[base])) if base in runs else None
        p, p_both = (("–", "–") if agent == base[0] or counts is None
                     else (f"{fisher_one_sided(*counts):.3f}", f"{fisher_two_sided(*counts):.3f}"))
        median = f"{np.median(arrivals):.0f}" if arrivals else "–"
        n = f"{len(seeds)}" + (f" ({stopped} stopped)" if stopped else "")
        lines.append(f"| {scheme} | {LABELS[agent]} | {n} | {common_steps(complete(seeds) or seeds)[-1]} "
                     f"| {len(arrivals)} | {len(arrivals) / len(seeds):.2f} | [{low:.2f}, {high:.2f}] "
                     f"| {p} | {p_both} | {median} | {staying} |")
    lines += ["", "'arrived': seeds with an arrival step (table above) within their budget; 'rate': arrived / seeds, "
              "with its 95% Wilson score interval (no continuity correction); 'p vs plain': one-sided Fisher exact "
              "test that the agent arrives more often than the plain learner (TD3, or SAC for the SAC agents) under "
              "the same scheme and input scale (small: unlikely by chance), and the two-sided test that the two rates "
              "differ (small also when the plain learner arrives more often); 'median arrival step': over the seeds "
              "that arrived only; 'at 480 at the last step': seeds whose last evaluation still meets the arrival "
              "criterion; 'stopped': seeds that stopped on a non-finite loss, counted as not arrived."]
    return "\n".join(lines) + "\n"


def rate_cell(k: int, n: int) -> str:
    low, high = wilson_interval(k, n)
    return f"{k}/{n} = {k / n:.2f} [{low:.2f}, {high:.2f}]"


def authors_rates_table(runs, authors) -> str:
    """Our arrival rate against the authors' at our budget (same steps, same criterion), their rate over their
    2M steps, and a two-sided Fisher exact test of whether our rate and theirs differ."""
    limit = budget(runs)
    lines = [f"| scheme | agent | ours by {limit} | authors by {limit} | p (ours vs authors) "
             f"| authors by {CASE_STUDY_STEPS} |", "|---|---|---|---|---|---|"]
    for scheme, agent in present(runs):
        if (agent, scheme) not in authors:
            continue
        ours, theirs = runs[(agent, scheme)], authors[(agent, scheme)]
        k, n = len(arrivals_by(ours, limit)), len(ours)
        k_a, n_a = len(arrivals_by(theirs, limit)), len(theirs)
        lines.append(f"| {scheme} | {LABELS[agent]} | {rate_cell(k, n)} | {rate_cell(k_a, n_a)} "
                     f"| {fisher_two_sided(k, n, k_a, n_a):.3f} | {rate_cell(len(arrivals_by(theirs)), n_a)} |")
    lines += ["", "Arrived seeds / seeds = rate [95% Wilson interval], by the given step; 'p (ours vs authors)': "
              "two-sided Fisher exact test that the two rates at our budget differ (small: unlikely by chance). "
              f"Authors: {SOURCE}, 10 seeds x 2M steps."]
    return "\n".join(lines) + "\n"


def scale_table(runs) -> str:
    """Each agent at its two input scales (raw states, and bounded dimensions scaled onto [-1, 1]): the arrival
    rates side by side, a one-sided Fisher exact test that the scaled one arrives more often, and a two-sided one."""
    lines = ["| scheme | agent | raw | scaled | p (scaled arrives more often) | p (two-sided) |",
             "|---|---|---|---|---|---|"]
    for scheme, agent in present(runs):
        other = at_other_scale(agent)
        if input_scale(agent) != "raw" or (other, scheme) not in runs:
            continue
        raw, scaled = runs[(agent, scheme)], runs[(other, scheme)]
        k_r, k_s = len(arrivals_by(raw)), len(arrivals_by(scaled))
        name = agent if agent in BASE_AGENTS else other
        lines.append(f"| {scheme} | {LABELS[name]} | {rate_cell(k_r, len(raw))} | {rate_cell(k_s, len(scaled))} "
                     f"| {fisher_one_sided(k_s, len(scaled), k_r, len(raw)):.3f} "
                     f"| {fisher_two_sided(k_s, len(scaled), k_r, len(raw)):.3f} |")
    lines += ["", "Arrived seeds / seeds = rate [95% Wilson interval] over each run's budget (runs that stopped on "
              "a non-finite loss count as not arrived); 'raw': the networks and the hypothesis model saw s in "
              "[0, 600], 'scaled': s mapped onto [-1, 1] (--scale-bounded-obs), everything else the same."]
    return "\n".join(lines) + "\n"


def per_seed_table(runs, scheme: str) -> str:
    """Rows seeds, columns agents: each run's arrival step, return and value-curve peak at its last evaluation."""
    agents = [agent for s, agent in present(runs) if s == scheme]
    by_run = {(agent, r["seed"]): r for agent in agents for r in runs[(agent, scheme)]}
    seeds = sorted({seed for _, seed in by_run})
    lines = ["| seed | " + " | ".join(LABELS[a] for a in agents) + " |", "|---|" + "---|" * len(agents)]
    for seed in seeds:
        cells = []
        for agent in agents:
            run = by_run.get((agent, seed))
            if run is None:
                cells.append("")
                continue
            last = int(run["steps"][-1])
            peak = run["value_peak"].get(last)
            cells.append(f"{arrival_cell(arrival_step(run['near']), run=run)}; {run['returns'][-1]:.1f}; "
                         + ("–" if peak is None else f"{peak:.0f}"))
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    lines += ["", "Each cell: arrival step (as in the arrival table: starred when no longer at 480 at the last "
              "evaluation); mean evaluation return at the run's last evaluation; state where its value curve peaks "
              "there ('–': no curve at that step)."]
    return "\n".join(lines) + "\n"


def value_at(run, step: int, key: str) -> float:
    """A run's return ('returns') or near-480 fraction ('near') at one evaluation step."""
    if key == "near":
        return run["near"][step]
    return float(run["returns"][run["steps"].tolist().index(step)])


def fixed_step_table(runs, authors=None) -> str:
    picks = summary_steps(common_steps(complete([r for group in runs.values() for r in group])))
    lines = ["| scheme | agent | seeds | " + " | ".join(f"return @ {s}" for s in picks) + " | "
             + " | ".join(f"near 480 @ {s}" for s in picks) + " |",
             "|---|---|---|" + "---|" * (2 * len(picks))]
    # the authors evaluated every 5000 steps: a folder evaluated elsewhere gets no rows of theirs
    authors = authors if authors and all(set(picks) <= set(r["near"]) for g in authors.values() for r in g) else None
    sources = [("", runs)] + ([(" (authors)", authors)] if authors else [])
    for scheme, agent in present(runs):
        for suffix, group in sources:
            if (agent, scheme) not in group:
                continue
            seeds = complete(group[(agent, scheme)])
            if not seeds:
                continue
            cells = [mean_std([value_at(r, step, key) for r in seeds]) for key in ("returns", "near") for step in picks]
            lines.append(f"| {scheme} | {LABELS[agent]}{suffix} | {len(seeds)} | " + " | ".join(cells) + " |")
    lines += ["", "'return': mean evaluation return (10 episodes from U(0, 600)); 'near 480': fraction of "
              f"evaluation states in [{NEAR_BAND[0]:.2f}, {NEAR_BAND[1]:.2f}); both mean ± std over seeds, at the "
              f"evaluation steps nearest to {', '.join(f'{q:g}' for q in SUMMARY_FRACTIONS)} of the last step all "
              "runs share; runs that stopped on a non-finite loss are left out (they have no evaluation there)."
              + (f" Rows '(authors)': their runs ({SOURCE}) at the same steps." if authors else "")]
    return "\n".join(lines) + "\n"


def location_table(runs) -> str:
    """Where our runs' evaluation states are at the last step all runs share: near the global maximum (480), near
    the local one (240, the same band around it), elsewhere; and the seeds with at least half of them at each
    maximum. A run that never reaches 480 may still have learned the local maximum, which the return hides."""
    step = budget(runs)
    lines = [f"| scheme | agent | seeds | near 480 @ {step} | near 240 @ {step} | elsewhere @ {step} "
             "| seeds mostly near 480 | seeds mostly near 240 |", "|---|---|---|---|---|---|---|---|"]
    for scheme, agent in present(runs):
        seeds = complete(runs[(agent, scheme)])
        if not seeds:
            continue
        near = [r["near"][step] for r in seeds]
        local = [fraction_near_maximum(r["states"][step], LOCAL_BAND) for r in seeds]
        elsewhere = [float(np.mean(~in_band(r["states"][step], NEAR_BAND) & ~in_band(r["states"][step], LOCAL_BAND)))
                     for r in seeds]
        mostly = [sum(f >= ARRIVAL_FRACTION for f in fractions) for fractions in (near, local)]
        lines.append(f"| {scheme} | {LABELS[agent]} | {len(seeds)} | {mean_std(near)} | {mean_std(local)} "
                     f"| {mean_std(elsewhere)} | {mostly[0]} | {mostly[1]} |")
    lines += ["", f"Fractions of the evaluation states (10 episodes from U(0, 600)) near 480, in [{NEAR_BAND[0]:.2f}, "
              f"{NEAR_BAND[1]:.2f}), near 240, in [{LOCAL_BAND[0]:.2f}, {LOCAL_BAND[1]:.2f}) (the authors' histogram "
              "bins whose centres lie within 30 of each maximum), and elsewhere: mean ± std over seeds; 'mostly': at "
              f"least {ARRIVAL_FRACTION:g} of them there. Runs that stopped on a non-finite loss are left out."]
    return "\n".join(lines) + "\n"


def peak_cell(peaks: list[float]) -> str:
    near = int(in_band(np.asarray(peaks), NEAR_BAND).sum())
    return f"{np.median(peaks):.0f} [{min(peaks):.0f}–{max(peaks):.0f}], {near}/{len(peaks)} near 480"


def value_peak_table(runs, authors=None, steps=VALUE_PEAK_STEPS) -> str:
    """Where each group's value curve peaks at the given steps: the median state of the maximum over seeds,
    its range, and how many seeds peak near 480; the authors' runs beside ours."""
    have = {step for group in runs.values() for r in group for step in r["values"]}
    steps = [s for s in steps if s in have] or [budget(runs)]  # a short grid: its last step
    sources = [("ours", runs)] + ([("authors", authors)] if authors else [])
    lines = ["| scheme | agent | runs | " + " | ".join(f"peak @ {s}" for s in steps) + " |",
             "|---|---|---|" + "---|" * len(steps)]
    for scheme, agent in present(runs):
        for name, group in sources:
            seeds = group.get((agent, scheme), [])
            cells = []
            for step in steps:
                peaks = [r["value_peak"][step] for r in seeds if step in r["value_peak"]]
                cells.append(peak_cell(peaks) if peaks else "–")
            if seeds and any(c != "–" for c in cells):
                lines.append(f"| {scheme} | {LABELS[agent]} | {name} | " + " | ".join(cells) + " |")
    lines += ["", "State s where the min-max normalised value curve (the mean of min(Q1, Q2) over the two unit "
              "steps that land on s; ALH critics given the h' left by the evaluation) is largest: median over the "
              "seeds that have a curve at that step [min–max], and the seeds whose peak lies near 480. Our runs have "
              "a curve at every evaluation when they ran with --save-value-curves, else only at their last step; "
              "'–': no run of the group has one there."]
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


def results_markdown(runs, authors=None) -> str:
    """Every table of results.md; ``authors`` (authors_runs.case_study_runs()) adds their runs beside ours."""
    authors = {key: seeds for key, seeds in (authors or {}).items() if key in runs} or None
    sections = [("Arrival at s = 480, per seed", arrival_table(runs, authors)),
                ("Arrival rate over seeds", rates_table(runs))]
    if authors:
        sections.append(("Arrival rate: ours against the authors' runs", authors_rates_table(runs, authors)))
    if any(input_scale(agent) == "raw" and (at_other_scale(agent), scheme) in runs for scheme, agent in present(runs)):
        sections.append(("Input scale: the same agent on raw and on scaled states", scale_table(runs)))
    sections += [("Return and time near s = 480 at fixed steps", fixed_step_table(runs, authors)),
                 ("Where the evaluation states are at the end", location_table(runs)),
                 ("Where the value curve peaks", value_peak_table(runs, authors)),
                 *[(f"Per seed, {scheme} scheme", per_seed_table(runs, scheme))
                   for scheme in SCHEMES if any(s == scheme for s, _ in present(runs))],
                 ("Time per run", time_table(runs))]
    return "\n".join(f"## {title}\n\n{table}" for title, table in sections)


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
    arrival = arrival_step(run["near"])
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
    # six agents get narrower panels, not a wider figure than the others
    width, height = min(FIGURE_WIDTH, 1.5 + 2.5 * len(agents)), 1.4 + 0.9 * len(seeds)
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
    save_png(fig, path)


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
    fig, axes = plt.subplots(rows, cols, figsize=(FIGURE_WIDTH, 1.2 + 2.3 * rows),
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
    save_png(fig, path)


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
    fig, axes = plt.subplots(2, len(schemes), figsize=(FIGURE_WIDTH, 6.5), sharex=True, squeeze=False,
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
    save_png(fig, path)


def plot_eval_returns(runs, path: Path):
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
    save_png(fig, path)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, nargs="+", default=[DEFAULT_RESULTS],
                        help="one or more results folders of experiments/case_study.py")
    parser.add_argument("--out", type=Path, default=None, help="default: <first results folder>/figures")
    parser.add_argument("--agents", nargs="+", choices=list(AGENTS), default=None,
                        help="report only these agents (default: every agent with finished runs)")
    parser.add_argument("--schemes", nargs="+", choices=list(SCHEMES), default=None,
                        help="report only these schemes (default: every scheme with finished runs)")
    parser.add_argument("--seeds", type=int, default=None,
                        help="report only seeds 1 to this (default: every finished seed)")
    parser.add_argument("--value-step", type=int, default=None,
                        help="evaluation step of the value-curve figure (default: the last step all runs share)")
    parser.add_argument("--authors", action=argparse.BooleanOptionalAction, default=True,
                        help="put the authors' published runs beside ours (experiments/reference/authors)")
    opts = parser.parse_args(argv)
    out = opts.out or opts.results[0] / "figures"
    out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for folder in opts.results:
        for key, seeds in load_results(folder).items():
            if key in runs:
                raise SystemExit(f"plot_case_study.py: error: {key[0]} under the {key[1]} scheme is in two --results "
                                 f"folders (the second: {folder}); give each agent's runs once")
            runs[key] = [r for r in seeds if opts.seeds is None or r["seed"] <= opts.seeds]
    runs = {key: seeds for key, seeds in runs.items() if seeds and (opts.agents is None or key[0] in opts.agents)
            and (opts.schemes is None or key[1] in opts.schemes)}
    if not runs:
        raise SystemExit(f"plot_case_study.py: error: no finished run has a seed from 1 to {opts.seeds}")
    authors = {key: seeds for key, seeds in case_study_runs().items() if key in runs} if opts.authors else {}
    step = opts.value_step or budget(runs)
    if not any(step in r["values"] for group in runs.values() for r in group):
        raise SystemExit(f"plot_case_study.py: error: no run has a value curve at step {step}; runs made with "
                         "--save-value-curves have one at every evaluation, older runs only at their last step")
    for scheme in SCHEMES:
        if any((a, scheme) in runs for a in AGENTS):
            plot_state_distributions(runs, scheme, out / f"state_distribution_{scheme}.png")
    plot_value_curves(runs, out / "value_curves.png", step, authors)
    plot_eval_returns(runs, out / "eval_returns.png")
    if authors:
        plot_authors_curves(runs, authors, out / "authors_curves.png")
    (out / "results.md").write_text(results_markdown(runs, authors))
    print(f"figures and results.md written to {out}")


if __name__ == "__main__":
    main()
