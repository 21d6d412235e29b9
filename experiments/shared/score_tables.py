"""The markdown that both sweep reports (mujoco/report.py, offline/report.py) print for final scores: the IQM
table, the probability-of-improvement table, and their number and interval cells."""

from __future__ import annotations

import math

from experiments.shared.stats import improvement_with_ci, iqm_with_ci


def number(x: float, digits: int) -> str:
    """x with ``digits`` decimals, never "-0.0"."""
    return f"{round(x, digits) + 0.0:.{digits}f}"


def interval(lo: float, hi: float, digits: int) -> str:
    """A confidence interval cell; stats.bootstrap_ci leaves none where a task has a single run."""
    if math.isnan(lo):
        return "n/a (a task has one run)"
    return f"[{number(lo, digits)}, {number(hi, digits)}]"


def iqm_lines(scores, variants: list[str], heading: str, label=str) -> list[str]:
    """The IQM table of final scores ({variant: {env: scores}}), one row per variant."""
    lines = ["", f"## {heading}", "", "| variant | runs | IQM | 95% CI |", "|---|---|---|---|"]
    for v in variants:
        point, lo, hi = iqm_with_ci(scores[v])
        n = sum(len(x) for x in scores[v].values())
        lines.append(f"| {label(v)} | {n} | {number(point, 1)} | {interval(lo, hi, 1)} |")
    return lines


def improvement_lines(scores, pairs: list[tuple[str, str]], heading: str, label=str) -> list[str]:
    """The P(X > Y) table for each (X, Y) pair of variants; nothing without pairs."""
    if not pairs:
        return []
    lines = ["", f"## {heading}", "", "| comparison | P(X > Y) | 95% CI |", "|---|---|---|"]
    for x, y in pairs:
        point, lo, hi = improvement_with_ci(scores[x], scores[y])
        lines.append(f"| {label(x)} > {label(y)} | {number(point, 2)} | {interval(lo, hi, 2)} |")
    return lines
