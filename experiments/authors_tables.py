"""docs/authors_tables.md: the paper's Tables 1 to 4 from the authors' published runs alone
(experiments/reference/authors), with this project's aggregation, beside the printed Table 4."""

from __future__ import annotations

from experiments.mujoco.report import TABLE1_LABELS, p_value, table1_lines, table2_lines
from experiments.offline.report import ALL_DATASETS, as_datasets, table3_lines, table4, table4_lines
from experiments.shared.authors_runs import PAPER_STEPS, SOURCE, mujoco_runs, offline_runs
from experiments.shared.stats import difference_test, holm_adjusted, values_at

PAPER_TASKS = ["HalfCheetah-v3", "Hopper-v3", "Walker2d-v3", "Ant-v3", "Humanoid-v3", "Reacher-v2",
               "InvertedDoublePendulum-v2", "InvertedPendulum-v2"]
PAPER_TABLE1 = ["td3-alh-a", "td3-alh-g", "td3-plain", "mbpo", "ddpg-plain", "ppo"]  # the paper's column order
ALH_PAIRS = [(agent, mode) for agent in ("td3", "ddpg") for mode in ("alh-g", "alh-a")]
# The paper's Table 4 as printed: (aggregate, setting) -> (ALH+BC, ALH) percent; its Max row is not what the
# authors' files give (see the README), so the authors' report prints it beside the computed one.
PAPER_TABLE4 = {("Max", "no-detach"): (36.92, 2.56), ("Max", "no-localization"): (99.43, 114.78),
                ("Max", "no-adaptation"): (101.43, 100.63), ("Average", "no-detach"): (30.98, -5.92),
                ("Average", "no-localization"): (99.70, 88.31), ("Average", "no-adaptation"): (97.98, 98.62)}
AUTHORS_PAGE = "docs/authors_tables.md"  # authors_report(), committed: a reader sees it without running anything


def authors_report() -> str:
    """The markdown page of the paper's Tables 1 to 4 from the authors' published runs alone."""
    online = mujoco_runs()
    online = {env: online[env] for env in PAPER_TASKS}
    offline = as_datasets(offline_runs())
    lines = ["# The paper's tables from the authors' published runs", "",
             "Tables 1 to 4 of \"Augmenting Decision with Hypothesis in Reinforcement Learning\" (ICML 2024) from "
             f"the per-seed evaluation results its authors published ({SOURCE}), which "
             "[experiments/reference/authors](../experiments/reference/authors/README.md) holds as CSV with their "
             "provenance: every number here comes from the authors' runs, none from a run of this project. Their "
             "tasks are gym's v2/v3 (mujoco-py) and D4RL's -v2 datasets; a cell is the best point of the "
             "seed-averaged curve up to 1M steps, ± the std across seeds there. Where these cells and the printed "
             "tables differ, [authors_runs.md](authors_runs.md) lists it.", "",
             f"Regenerate this page with `python -m experiments.aggregate --authors --out {AUTHORS_PAGE}`.", ""]
    lines += table1_lines(online, PAPER_TABLE1, "Table 1: TD3 with ALH and the baselines (the paper's columns)",
                          TABLE1_LABELS.get)
    lines += ["", *table1_lines(online, ["ddpg-alh-a", "ddpg-alh-g", "ddpg-plain"],
                                "Table 1, DDPG with ALH (in their files, not in the paper; normalised among these "
                                "three)", TABLE1_LABELS.get)]
    lines += ["", "## ALH minus the plain agent at 1M steps, per task (their seeds)", "",
              "| task | " + " | ".join(f"{a}-{m} - {a}-plain" for a, m in ALH_PAIRS) + " |", "|---|---|---|---|---|"]
    tests = {(env, a, m): difference_test(values_at(per[f"{a}-{m}"], PAPER_STEPS),
                                          values_at(per[f"{a}-plain"], PAPER_STEPS))
             for env, per in online.items() for a, m in ALH_PAIRS}
    holm = {}
    for agent in ("td3", "ddpg"):  # one family per learner: its tasks x 2 variants
        keys = [k for k in tests if k[1] == agent]
        holm.update(zip(keys, holm_adjusted([tests[k][3] for k in keys]), strict=True))
    for env in online:
        cells = []
        for a, m in ALH_PAIRS:
            point, lo, hi, p = tests[env, a, m]
            cell = f"{point:+.1f} [{lo:.1f}, {hi:.1f}], {p_value(p)}, Holm {holm[env, a, m]:.2g}"
            cells.append(f"**{cell}**" if holm[env, a, m] < 0.05 else cell)
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    lines += ["", "Mean final return of the ALH variant minus the plain agent's, 10 seeds each, with its 95% Welch "
                  "t-interval (per comparison) and the two-sided p of the exact permutation test of the difference "
                  f"in means. Each learner's {2 * len(online)} comparisons ({len(online)} tasks x 2 variants) are one "
                  "family; 'Holm' is the p adjusted over it by Holm's step-down method (stats.holm_adjusted), and a "
                  "difference holds (bold) only where that is below 0.05."]
    lines += table2_lines(online, "HalfCheetah-v3", "td3")
    lines += ["", *table3_lines(offline, "D4RL-normalised score (5 seeds, 1M gradient steps)", True, paper_row=False)]
    lines += table4_lines(offline, "D4RL-normalised score, the five halfcheetah datasets")
    t4 = {base: table4(offline, base)[ALL_DATASETS] for base in ("alh-bc", "alh")}
    lines += ["", "## Table 4: the authors' files against the printed table", "",
              "| aggregate | setting | ALH+BC, files | ALH+BC, printed | ALH, files | ALH, printed |",
              "|---|---|---|---|---|---|"]
    for (aggregate, setting), printed in PAPER_TABLE4.items():
        lines.append(f"| {aggregate} | {setting.replace('-', ' ')} | {t4['alh-bc'][(aggregate, setting)]:.2f}% "
                     f"| {printed[0]:.2f}% | {t4['alh'][(aggregate, setting)]:.2f}% | {printed[1]:.2f}% |")
    return "\n".join(lines) + "\n"
