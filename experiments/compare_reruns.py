"""Whether runs made again compute the same numbers as the committed ones: for every finished run of --rerun that
--original also holds (same folder name: agent and scheme, or env and variant, and seed), whether their eval.csv
files are identical, and if not, the first evaluation step where they differ, the largest difference in an episode's
return, and, for case-study runs, each run's arrival step at s = 480 (experiments/case_study_runs.arrival_step). A
rerun with a shorter budget is compared on the evaluations it made (the training loop does not look at
--total-timesteps), so a short rerun checks a long run's first steps.

    python experiments/compare_reruns.py --original experiments/results/case_study_30seeds \
        --rerun experiments/results/case_study_raw_rerun
    python experiments/compare_reruns.py --original experiments/results/sweep_hopper-200k \
        --rerun experiments/results/hopper_rerun_check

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
    """One row: the last step compared, identical, first differing step, largest |difference| of an episode return,
    both arrivals (None for a run that never arrives; no arrivals for sweep runs, which save no states)."""
    a, b = eval_rows(original), eval_rows(rerun)
    n = len(b)
    if len(a) < n or a.shape[1] != b.shape[1] or not np.array_equal(a[:n, 0], b[:, 0]):
        raise SystemExit(f"compare_reruns.py: error: {rerun} did not evaluate at {original}'s steps (or with as "
                         "many episodes); rerun with its evaluation frequency and episodes, and a budget no longer")
    if len(a) == n:
        identical = filecmp.cmp(original / EVAL, rerun / EVAL, shallow=False)
    else:  # a prefix: the numbers of the evaluations both made
        identical = np.array_equal(a[:n], b)
    first, largest = None, 0.0
    if not identical:
        differs = np.abs(a[:n, 3:] - b[:, 3:]).max(axis=1)
        first, largest = int(b[np.argmax(differs > 0), 0]) if differs.any() else None, float(differs.max())
    case_study = (original / "eval_states.npz").is_file() and (rerun / "eval_states.npz").is_file()
    return {"through": int(b[-1, 0]), "identical": identical, "first": first, "largest": largest,
            "arrival": (run_arrival(original), run_arrival(rerun)) if case_study else None}


def markdown(rows: list[tuple[str, str, int, dict]]) -> str:
    lines = ["| agent or env | scheme or variant | seed | evaluations through | eval.csv | first step that differs "
             "| largest return difference | arrival (original, rerun) |", "|---|---|---|---|---|---|---|---|"]
    tally = defaultdict(lambda: [0, 0, 0, False])  # runs, identical, same arrival, whether arrivals exist
    for agent, scheme, seed, row in rows:
        arrivals = "–" if row["arrival"] is None else ", ".join("never" if s is None else str(s)
                                                                 for s in row["arrival"])
        same = "identical" if row["identical"] else "differs"
        lines.append(f"| {LABELS.get(agent, agent)} | {scheme} | {seed} | {row['through']} | {same} "
                     f"| {row['first'] or '–'} | {row['largest']:.6g} | {arrivals} |")
        counts = tally[(agent, scheme)]
        counts[0] += 1
        counts[1] += row["identical"]
        if row["arrival"] is not None:
            counts[2] += row["arrival"][0] == row["arrival"][1]
            counts[3] = True
    lines.append("")
    lines += [f"{LABELS.get(agent, agent)} ({scheme}): {same} of {n} runs identical"
              + (f", {arrived} of {n} with the same arrival step." if arrivals else ".")
              for (agent, scheme), (n, same, arrived, arrivals) in tally.items()]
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
