"""Tables and learning curves from a sweep's results folder (reads nothing else).

    python -m experiments.aggregate --results experiments/results/sweep_small [--out DIR]
    python -m experiments.aggregate --results experiments/results/sweep_hopper-200k --compare-at 100000 150000 200000
    python -m experiments.aggregate --authors [--out docs/authors_tables.md]

Writes into --out (default: <results>/aggregate): results.md and curves_<agent>.png (the paper's
Figures 8 and 10), ablations_<agent>_<env>.png (Figure 9) when the sweep has ablations. The tables are
experiments/mujoco/report.py's and experiments/offline/report.py's, the page of --authors
experiments/authors_tables.py's.

* Table 1 (the paper's definition): per task and variant, the best point of the seed-averaged
  evaluation curve, +- the standard deviation across seeds (ddof = 0) at that point; the
  normalised score is 100 x min-max across the listed variants per task, and its average.
* What the paper lacks (rliable's method): per variant, the interquartile mean (IQM) of the final
  normalised scores of all runs, with a 95% stratified (per task) percentile-bootstrap interval;
  and the probability that an ALH variant improves on the plain agent, P(X > Y) averaged over
  tasks, with its interval. A run's final score is its last evaluation, min-max normalised per
  task across the variants' seed-averaged final returns.
* Table 2: each ablation's Max (best point) and Average (mean over the curve) aggregates, in
  percent of the full method, when the sweep has ablations.

An offline results folder (sweep.py --preset offline-*: folders <dataset>__<method>__seed<k> of the
offline methods, or eval.csv files with D4RL-normalised `score_mean`) gets the paper's Appendix C
instead, on the normalised scores (raw returns, said in every heading, when a run lacks them):
* Table 3: per dataset and method, the best point of the seed-averaged score curve +- the std
  across seeds there; then per-environment and overall averages of these best scores, and the
  paper's published averages as a reference row (theirs: D4RL -v2, not ours).
* Table 4, when the grid has ablations: each ablation's Max and Average aggregates in percent of
  the full ALH+BC, per dataset and averaged over datasets.
* The IQM of the final scores (the last evaluation of each run, already normalised, so no min-max)
  with a 95% bootstrap interval stratified by dataset, and P(X > TD3+BC) per method.
* offline_curves.png (Figure 11) and offline_ablations.png (Figure 12): score vs gradient step.

Either report ends with where its runs came from: per task (or dataset) and variant, the code revisions, CPUs and
library versions that done.json records for each invocation that trained a run (shared/provenance.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cleanrl_alh.plumbing.eval_csv import SCORE
from experiments.authors_tables import AUTHORS_PAGE, authors_report
from experiments.mujoco import report as online_report
from experiments.offline import report as offline_report
from experiments.shared.authors_runs import mujoco_runs, offline_runs
from experiments.shared.outputs import write_report
from experiments.shared.provenance import sweep_provenance_table
from experiments.shared.runs import sweep_curves, value_column


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.aggregate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, help="a results folder of experiments/sweep.py")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"default: <results>/aggregate; with --authors, a markdown file to write ({AUTHORS_PAGE})")
    parser.add_argument("--authors", action="store_true",
                        help="print the paper's Tables 1 to 4 from the authors' published runs alone "
                             "(experiments/reference/authors); no --results needed")
    parser.add_argument("--compare-at", type=int, nargs="+", default=None, metavar="STEP",
                        help="online: the evaluation steps at which ours and the authors' runs are compared (default: "
                             "those nearest to 1/3, 2/3 and all of our budget)")
    parser.add_argument("--beside-authors", action=argparse.BooleanOptionalAction, default=True,
                        help="put the authors' runs of the same tasks beside ours in the report of --results")
    opts = parser.parse_args(argv)
    if opts.authors:
        text = authors_report()
        if opts.out:
            write_report(opts.out, text)
        print(text)
        return
    if opts.results is None:
        parser.error("give --results DIR (a sweep's results folder), or --authors")
    column = value_column(opts.results)
    runs = sweep_curves(opts.results, column)
    if not runs:
        raise SystemExit(f"aggregate.py: error: no finished runs in {opts.results}; run experiments/sweep.py first")
    evaluated = online_report.evaluated_steps(*runs.values())
    if opts.compare_at and not set(opts.compare_at) <= evaluated:
        parser.error(f"--compare-at {min(set(opts.compare_at) - evaluated)} is not a step that every finished run "
                     f"evaluated at (those are {', '.join(map(str, sorted(evaluated)[:3]))}, ... "
                     f"{max(evaluated, default=0)}); give steps of the runs' eval.csv")
    out = opts.out or opts.results / "aggregate"
    if offline_report.is_offline(runs, column):
        text = offline_report.report(runs, out, column == SCORE, offline_runs() if opts.beside_authors else None)
        labels = ["dataset", "method"]
    else:
        text = online_report.report(runs, out, mujoco_runs() if opts.beside_authors else None, opts.compare_at,
                                    online_report.run_times(opts.results))
        labels = ["task", "variant"]
    text += "\n## Where the runs came from\n\n" + sweep_provenance_table(opts.results, labels)
    write_report(out / "results.md", text)
    print(text)
    print(f"written to {out}")


if __name__ == "__main__":
    sys.exit(main())
