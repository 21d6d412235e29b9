"""Whether case-study runs made again compute the same numbers as the committed ones: for every finished run of
--rerun that --original also holds (same agent, scheme and seed), whether their eval.csv files are identical, and
if not, the first evaluation step where they differ, the largest difference in an episode's return, and each run's
arrival step at s = 480 (experiments/case_study_runs.arrival_step).

    python experiments/compare_reruns.py --original experiments/results/case_study_30seeds \
        --rerun experiments/results/case_study_raw_rerun

Prints a markdown table, then one line per agent that counts identical runs and runs with the same arrival.
"""

from __future__ import annotations

import argparse
import filecmp
from collections import defaultdict
from pathlib import Path

import numpy as np

from experiments.case_study_runs import LABELS, arrival_step, fraction_near_maximum
from experiments.runs import EVAL, finished_runs, read_eval_states


def eval_rows(folder: Path) -> np.ndarray:
    """eval.csv's rows as numbers (step, mean, std, return_0, ...)."""
    return np.loadtxt(folder / EVAL, delimiter=",", skiprows=1, ndmin=2)


def run_arrival(folder: Path) -> int | None:
    states = read_eval_states(folder / "eval_states.npz")
    return arrival_step({step: fraction_near_maximum(x) for step, x in states.items()})


def compare(original: Path, rerun: Path) -> dict:
    """One row: identical, first differing step, largest |difference| of an episode return, both arrivals."""
    identical = filecmp.cmp(original / EVAL, rerun / EVAL, shallow=False)
    first, largest = None, 0.0
    if not identical:
        a, b = eval_rows(original), eval_rows(rerun)
        if a.shape != b.shape or not np.array_equal(a[:, 0], b[:, 0]):
            raise SystemExit(f"compare_reruns.py: error: {original} and {rerun} evaluated at different steps; "
                             "compare runs of one budget and evaluation frequency")
        differs = np.abs(a[:, 3:] - b[:, 3:]).max(axis=1)
        first, largest = int(a[np.argmax(differs > 0), 0]) if differs.any() else None, float(differs.max())
    return {"identical": identical, "first": first, "largest": largest,
            "arrival": (run_arrival(original), run_arrival(rerun))}


def markdown(rows: list[tuple[str, str, int, dict]]) -> str:
    lines = ["| agent | scheme | seed | eval.csv | first step that differs | largest return difference "
             "| arrival (original, rerun) |", "|---|---|---|---|---|---|---|"]
    tally = defaultdict(lambda: [0, 0, 0])
    for agent, scheme, seed, row in rows:
        arrivals = ", ".join("never" if s is None else str(s) for s in row["arrival"])
        same = "identical" if row["identical"] else "differs"
        lines.append(f"| {LABELS.get(agent, agent)} | {scheme} | {seed} | {same} | {row['first'] or '–'} "
                     f"| {row['largest']:.6g} | {arrivals} |")
        counts = tally[(agent, scheme)]
        counts[0] += 1
        counts[1] += row["identical"]
        counts[2] += row["arrival"][0] == row["arrival"][1]
    lines.append("")
    lines += [f"{LABELS.get(agent, agent)} ({scheme}): {same} of {n} runs identical, {arrived} of {n} with the "
              f"same arrival step." for (agent, scheme), (n, same, arrived) in tally.items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--original", type=Path, required=True, help="the results folder of the committed runs")
    parser.add_argument("--rerun", type=Path, required=True, help="the results folder of the same runs made again")
    opts = parser.parse_args(argv)
    originals = {(agent, scheme, seed): folder for folder, agent, scheme, seed in finished_runs(opts.original)}
    rows = [(agent, scheme, seed, compare(originals[(agent, scheme, seed)], folder))
            for folder, agent, scheme, seed in finished_runs(opts.rerun) if (agent, scheme, seed) in originals]
    if not rows:
        raise SystemExit(f"compare_reruns.py: error: no finished run of {opts.rerun} is also in {opts.original}")
    rows.sort(key=lambda r: (r[0], r[1], r[2]))
    text = markdown(rows)
    print(text, end="")
    return text


if __name__ == "__main__":
    main()
