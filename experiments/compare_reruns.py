"""Whether runs made again compute the same numbers as the committed ones: for every finished run of --rerun that
--original also holds (same folder name: agent and scheme, or env and variant, and seed), whether their eval.csv
files are identical, and if not, the first evaluation step where they differ, the largest difference in an episode's
return, and, for case-study runs, each run's arrival step at s = 480 (experiments/case_study/runs.arrival_step). A
rerun with a shorter budget is compared on the evaluations it made (the training loop does not look at
--total-timesteps), so a short rerun checks a long run's first steps.

    python -m experiments.compare_reruns --original experiments/results/case_study_30seeds \
        --rerun experiments/results/case_study_raw_rerun
    python -m experiments.compare_reruns --original experiments/results/sweep_hopper-200k \
        --rerun experiments/results/hopper_rerun_check

Prints a markdown table, then one line per agent that counts identical runs and runs with the same arrival.
"""

from __future__ import annotations

import argparse
import filecmp
from collections import defaultdict
from pathlib import Path

import numpy as np

from cleanrl_alh.plumbing.eval_csv import EVAL_CSV, STEP, episode_returns, eval_columns, read_eval_table
from experiments.case_study.runs import LABELS, arrival_step, fraction_near_maximum
from experiments.shared.runs import finished_runs, read_eval_states


def equal(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Elementwise equality of two columns, NaN (a row with fewer episodes than the widest) equal to NaN."""
    return (x == y) | (np.isnan(x) & np.isnan(y))


def run_arrival(folder: Path) -> int | None:
    states = read_eval_states(folder / "eval_states.npz")
    return arrival_step({step: fraction_near_maximum(x) for step, x in states.items()})


def compare(original: Path, rerun: Path) -> dict:
    """One row: the last step compared, identical, first differing step, largest |difference| of an episode return,
    both arrivals (None for a run that never arrives; no arrivals for sweep runs, which save no states). The two
    eval.csv files are compared column by column, by name: step, mean, std, the scores of an offline run and every
    episode's return."""
    columns = eval_columns(original / EVAL_CSV)
    a, b = read_eval_table(original / EVAL_CSV), read_eval_table(rerun / EVAL_CSV)
    n = len(b[STEP])
    if len(a[STEP]) < n or eval_columns(rerun / EVAL_CSV) != columns or not np.array_equal(a[STEP][:n], b[STEP]):
        raise SystemExit(f"compare_reruns.py: error: {rerun} did not evaluate at {original}'s steps (or with as "
                         "many episodes); rerun with its evaluation frequency and episodes, and a budget no longer")
    if len(a[STEP]) == n:
        identical = filecmp.cmp(original / EVAL_CSV, rerun / EVAL_CSV, shallow=False)
    else:  # a prefix: the numbers of the evaluations both made
        identical = all(equal(a[c][:n], b[c]).all() for c in columns)
    first, largest = None, 0.0
    if not identical:
        differs = ~np.all([equal(a[c][:n], b[c]) for c in columns], axis=0)
        first = int(b[STEP][np.argmax(differs)]) if differs.any() else None
        largest = float(np.nanmax(np.abs(episode_returns(a)[:n] - episode_returns(b))))
    case_study = (original / "eval_states.npz").is_file() and (rerun / "eval_states.npz").is_file()
    return {"through": int(b[STEP][-1]), "identical": identical, "first": first, "largest": largest,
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
    parser = argparse.ArgumentParser(prog="python -m experiments.compare_reruns", description=__doc__.split("\n\n")[0])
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
