"""Figures (PNG) and markdown tables from the case-study results of experiments/case_study/run.py.

    python -m experiments.case_study.plot [--results experiments/results/case_study] [--out DIR]
    python -m experiments.case_study.plot --results experiments/results/case_study_sac \
        experiments/results/case_study_input_scale experiments/results/case_study_30seeds --seeds 10 \
        --schemes non-bias --agents td3 alh-g alh-a td3-scaled sac sac-raw sac-alh-g sac-alh-a \
        --out experiments/results/case_study_sac/figures_beside_td3

Several --results folders make one report of all their runs (SAC's grid beside TD3's, say); an agent and
scheme present in two of them is an error, so no run is counted twice (with --agents or --schemes, only among
those asked for).

Reaching the global maximum s = 480 is an event of single seeds (some seeds of an agent find it,
others never do), so everything here is reported per seed first, then as a rate over seeds.

Writes into --out (default: <results>/figures):
  state_distribution_non-bias.png, state_distribution_bias.png  (the paper's Figures 4 and 5, one
                                                                 panel per run: rows seeds, columns agents)
  value_curves.png                                               (Figures 3 and 6: mean and IQR over seeds)
  eval_returns.png                                               (Figure 7: mean and min-max over seeds)
  authors_curves.png                                             (ours beside the authors' runs; not with
                                                                 --no-authors)
  results.md                                                     (arrival per seed, arrival rates, fixed-step
                                                                 table, time per run)
The figures are experiments/case_study/figures.py's, the tables experiments/case_study/report.py's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.case_study.figures import draw_figures
from experiments.case_study.report import results_markdown
from experiments.case_study.run import AGENTS, DEFAULT_RESULTS, SCHEMES
from experiments.case_study.runs import budget, load_results
from experiments.shared.authors_runs import case_study_runs
from experiments.shared.outputs import write_report


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.case_study.plot", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, nargs="+", default=[DEFAULT_RESULTS],
                        help="one or more results folders of experiments/case_study/run.py")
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
    runs = {}
    for folder in opts.results:
        loaded = load_results(folder)
        if not loaded:
            raise SystemExit(f"plot_case_study.py: error: no finished runs in {folder}; run python -m "
                             "experiments.case_study.run")
        for key, seeds in loaded.items():
            if (opts.agents is not None and key[0] not in opts.agents) or (opts.schemes is not None
                                                                           and key[1] not in opts.schemes):
                continue  # not asked for: also not counted twice
            if key in runs:
                raise SystemExit(f"plot_case_study.py: error: {key[0]} under the {key[1]} scheme is in two --results "
                                 f"folders (the second: {folder}); give each agent's runs once")
            runs[key] = [r for r in seeds if opts.seeds is None or r["seed"] <= opts.seeds]
    runs = {key: seeds for key, seeds in runs.items() if seeds}
    if not runs:
        raise SystemExit(f"plot_case_study.py: error: no finished run has a seed from 1 to {opts.seeds}")
    authors = {key: seeds for key, seeds in case_study_runs().items() if key in runs} if opts.authors else {}
    step = opts.value_step or budget(runs)
    if not any(step in r["values"] for group in runs.values() for r in group):
        raise SystemExit(f"plot_case_study.py: error: no run has a value curve at step {step}; runs made with "
                         "--save-value-curves have one at every evaluation, older runs only at their last step")
    out = opts.out or opts.results[0] / "figures"
    draw_figures(runs, out, step, authors)
    write_report(out / "results.md", results_markdown(runs, authors))
    print(f"figures and results.md written to {out}")


if __name__ == "__main__":
    main()
