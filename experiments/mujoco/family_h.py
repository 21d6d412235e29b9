"""The planned family H of the HalfCheetah grid on standardised inputs (docs/mujoco.md, `--preset
halfcheetah-150k-norm`): five pairs of arms at 100k and 150k, the difference in mean evaluation return with its
per-comparison 95% Welch interval and the two-sided exact permutation p, and Holm's adjusted p over the ten, as
one markdown table; then family R, read afterwards (raw ALH-a against raw TD3, the halfcheetah-150k grid's
question on this grid's ten seeds), tested and corrected in the same way; then each arm's mean beside the
authors' runs of the same task.

    python -m experiments.mujoco.family_h --results experiments/results/sweep_halfcheetah-150k-norm
"""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.mujoco.report import TABLE1_LABELS
from experiments.shared.authors_runs import authors_task, mujoco_runs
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
FAMILY_R = [("R", "td3-alh-a", "td3-plain", "a hypothesis from M, or none (raw inputs both)")]
ARMS = ["td3-plain", "td3-alh-a", "td3-plain-norm", "td3-alh-a-norm-m-raw", "td3-alh-a-norm", "td3-plain-constant-h"]


def family_table(curves: dict, steps=STEPS, family=FAMILY_H, name="H", when="planned before the runs") -> str:
    """The family's comparisons whose two arms both have runs at a step, with Holm over those made."""
    rows, ps = [], []
    for step in steps:
        for row, arm, against, what in family:
            if not (curves.get(arm) and curves.get(against)):
                continue
            x, y = values_at(curves[arm], step), values_at(curves[against], step)
            point, low, high, p = difference_test(x, y)
            ps.append(p)
            rows.append(f"| {row} | {step // 1000}k | {TABLE1_LABELS[arm]} ({len(x)}) | {TABLE1_LABELS[against]} "
                        f"({len(y)}) | {what} | {point:+.1f} [{low:.1f}, {high:.1f}] ")
    if not rows:
        return f"No comparison of family {name} has runs of both its arms yet.\n"
    header = "| # | step | arm (seeds) | against (seeds) | what differs | difference [95% Welch] | p | Holm |"
    footnote = (f"{len(rows)} of the {len(family) * len(steps)} comparisons of family {name}, {when}: "
                "mean evaluation return of the arm minus that of the other, its per-comparison 95% Welch t-interval, "
                "the two-sided exact permutation p, and Holm's adjusted p over the comparisons here (a difference "
                "holds over the family where it is below 0.05).")
    return holm_table(header, rows, ps, footnote, p_format=lambda p: f"{p:.3g}")


def means_table(curves: dict, authors: dict | None, steps=STEPS) -> str:
    """Each arm's mean ± std over its seeds at each step, beside the authors' runs of the same variant and task
    ('–' where they ran none)."""
    theirs = (authors or {}).get(authors_task(ENV, authors), {})
    lines = ["| step | arm | ours: mean ± std (seeds) | authors: mean ± std (seeds) |", "|---|---|---|---|"]
    for step in steps:
        for arm in [a for a in ARMS if curves.get(a)]:
            cells = []
            for runs in (curves[arm], theirs.get(arm)):
                x = values_at(runs, step) if runs else None
                cells.append(f"{x.mean():.1f} ± {x.std():.1f} ({len(x)})" if x is not None else "–")
            lines.append(f"| {step // 1000}k | {TABLE1_LABELS[arm]} | {cells[0]} | {cells[1]} |")
    footnote = ("Mean ± std over seeds (std with ddof = 0, as the paper's tables) of the evaluation return; the "
                "authors' are HalfCheetah-v3 through mujoco-py, ours HalfCheetah-v4: a description, no test.")
    return "\n".join([*lines, "", footnote]) + "\n"


def grid_tables(curves: dict, authors: dict | None) -> list[str]:
    """The page's tables of the grid: family H, and once there are runs, family R and the means."""
    if not curves:
        return [family_table(curves)]
    return [family_table(curves), family_table(curves, family=FAMILY_R, name="R", when="read afterwards"),
            means_table(curves, authors)]


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.mujoco.family_h", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="a markdown file to write (default: print)")
    opts = parser.parse_args(argv)
    text = "\n".join(grid_tables(sweep_curves(opts.results).get(ENV, {}), mujoco_runs()))
    if opts.out is None:
        print(text, end="")
    else:
        write_report(opts.out, text)


if __name__ == "__main__":
    main()
