"""The planned family H of the HalfCheetah grid on standardised inputs (docs/mujoco.md, `--preset
halfcheetah-150k-norm`): five pairs of arms at 100k and 150k, the difference in mean evaluation return with its
per-comparison 95% Welch interval and the two-sided exact permutation p, and Holm's adjusted p over the ten, as
one markdown table.

    python -m experiments.mujoco.family_h --results experiments/results/sweep_halfcheetah-150k-norm
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.mujoco.report import TABLE1_LABELS
from experiments.shared.outputs import write_report
from experiments.shared.runs import sweep_curves
from experiments.shared.stats import difference_test, holm_table, values_at

ENV = "HalfCheetah-v4"
STEPS = (100_000, 150_000)
# (id, arm, against, what differs), in the page's order
FAMILY_H = [("H-a", "td3-plain-norm", "td3-plain", "standardised inputs, or raw"),
            ("H-b", "td3-alh-a-norm-m-raw", "td3-plain-norm", "a hypothesis from M on raw states, or none"),
            ("H-c", "td3-alh-a-norm-m-raw", "td3-alh-a-norm", "M's input (networks standardised)"),
            ("H-d", "td3-alh-a", "td3-plain-norm", "ALH-a on raw inputs, or TD3 on standardised ones"),
            ("H-e", "td3-alh-a", "td3-plain-constant-h", "a hypothesis from M, or a constant one")]


def family_table(curves: dict, steps=STEPS) -> str:
    """The family's comparisons whose two arms both have runs at a step, with Holm over those made."""
    rows, ps = [], []
    for step in steps:
        for name, arm, against, what in FAMILY_H:
            if not (curves.get(arm) and curves.get(against)):
                continue
            x, y = values_at(curves[arm], step), values_at(curves[against], step)
            point, low, high, p = difference_test(x, y)
            ps.append(p)
            rows.append(f"| {name} | {step // 1000}k | {TABLE1_LABELS[arm]} ({len(x)}) | {TABLE1_LABELS[against]} "
                        f"({len(y)}) | {what} | {point:+.1f} [{low:.1f}, {high:.1f}] ")
    if not rows:
        return "No comparison of family H has runs of both its arms yet.\n"
    header = "| # | step | arm (seeds) | against (seeds) | what differs | difference [95% Welch] | p | Holm |"
    footnote = (f"{len(rows)} of the {len(FAMILY_H) * len(steps)} comparisons of family H, planned before the runs: "
                "mean evaluation return of the arm minus that of the other, its per-comparison 95% Welch t-interval, "
                "the two-sided exact permutation p, and Holm's adjusted p over the comparisons here (a difference "
                "holds over the family where it is below 0.05).")
    return holm_table(header, rows, ps, footnote, p_format=lambda p: f"{p:.3g}")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.mujoco.family_h", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="a markdown file to write (default: print)")
    opts = parser.parse_args(argv)
    table = family_table(sweep_curves(opts.results).get(ENV, {}))
    if opts.out is None:
        print(table, end="")
    else:
        write_report(opts.out, table)


if __name__ == "__main__":
    main()
