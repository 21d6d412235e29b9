"""The case study's account (docs/case_study.md, "What the hypothesis carries, a plain agent given ALH's input
width, and the best arm on fresh seeds"), from the committed grids, as account.md and hypothesis_measures.png:

- the planned family W: plain TD3 given ALH's input width (td3-zero-h, td3-constant-h[-scaled]) against TD3 and
  ALH, arrival by 50k, two-sided Fisher exact, Holm over the six;
- the planned test C: scaled ALH-a with M raw against scaled TD3 on the fresh seeds 31 to 90, one-sided Fisher
  exact at 0.05, and the pooled 90 seeds as a description;
- for every pair of arms run on the same seeds, how many arriving seeds they share;
- the planned test D (a constant h on scaled networks against test C's arms on seeds 31 to 90, Holm over 2) and
  family B (start-only and bias-step TD3 against raw TD3 and the constant h, Holm over 4; family BS the same on
  scaled networks);
- what each measured arm's hypothesis carries (hypothesis_measures.json of measures.py): the median and
  range over seeds of every measure, and one panel a measure.

    python -m experiments.case_study.account --out experiments/results/case_study_width/figures
    python -m experiments.case_study.account --parts measures --out experiments/results/case_study_measures/figures
    python -m experiments.case_study.account --parts d b --out experiments/results/case_study_test_d/figures
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from experiments.case_study.measures import MEASURES
from experiments.case_study.runs import LABELS, arrival_step, complete, load_results
from experiments.shared.figures import CASE_STUDY, panel_grid, plt, save_png
from experiments.shared.outputs import write_report
from experiments.shared.runner import ROOT
from experiments.shared.stats import fisher_one_sided, fisher_two_sided, holm_table, p_text, wilson_interval

BUDGET = 50_000
PARTS = ("w", "c", "shared", "measures", "d", "b")
# arm -> (results folder under --results-root, agent): every arm of family W and the pairs it shares seeds with
ARMS = {"td3": ("case_study_raw_rerun", "td3"), "alh-g": ("case_study_raw_rerun", "alh-g"),
        "alh-a": ("case_study_raw_rerun", "alh-a"), "td3-scaled": ("case_study_input_scale", "td3-scaled"),
        "alh-a-scaled-m-raw": ("case_study_controls", "alh-a-scaled-m-raw"),
        "td3-zero-h": ("case_study_width", "td3-zero-h"), "td3-constant-h": ("case_study_width", "td3-constant-h"),
        "td3-constant-h-scaled": ("case_study_width", "td3-constant-h-scaled")}
FAMILY_W = [("td3-zero-h", "td3", "the initial weights' scale (input width); the same functions"),
            ("td3-constant-h", "td3", "a constant extra input, and the width"),
            ("alh-g", "td3-constant-h", "a hypothesis from M against a constant one (ALH-g)"),
            ("alh-a", "td3-constant-h", "a hypothesis from M against a constant one (ALH-a)"),
            ("td3-constant-h-scaled", "td3-scaled", "a constant extra input, and the width (scaled networks)"),
            ("alh-a-scaled-m-raw", "td3-constant-h-scaled", "a hypothesis from M on raw states against a constant "
             "one (scaled networks)")]
CONFIRM = ("case_study_confirm", "alh-a-scaled-m-raw", "td3-scaled")  # test C: folder, arm, against
# families D and B ("The constant input taken apart"): arm -> (folder, agent), then (arm, against, sides, what differs)
FRESH = {"td3-constant-h-scaled": ("case_study_test_d", "td3-constant-h-scaled"),
         "td3-scaled": ("case_study_confirm", "td3-scaled"),
         "alh-a-scaled-m-raw": ("case_study_confirm", "alh-a-scaled-m-raw")}
FAMILY_D = [("td3-constant-h-scaled", "td3-scaled", "one-sided", "a constant extra input, and the width (scaled "
             "networks)"),
            ("td3-constant-h-scaled", "alh-a-scaled-m-raw", "two-sided", "a constant h against a hypothesis from M "
             "on raw states (scaled networks)")]
CONTROLS = {f"td3-{kind}{scale}": ("case_study_bias_controls", f"td3-{kind}{scale}")
            for scale in ("", "-scaled") for kind in ("start-only", "bias-step")}
FAMILY_B = [("td3-start-only", "td3", "two-sided", "the constant h's start: first layers' initial weights and biases"),
            ("td3-start-only", "td3-constant-h", "two-sided", "W_h h learning as a second bias, k times as fast"),
            ("td3-bias-step", "td3", "two-sided", "the start, and a first-layer bias k times as fast"),
            ("td3-bias-step", "td3-constant-h", "two-sided", "nothing, if Adam's account holds")]
FAMILY_BS = [(f"{a}-scaled", f"{b}-scaled", sides, what) for a, b, sides, what in FAMILY_B]
# (folder, agent): the measured arms, in the table's order
MEASURED = [("case_study_measures", "alh-g"), ("case_study_measures", "alh-a-scaled"),
            ("case_study_measures", "alh-a-scaled-m-raw"), ("case_study_confirm", "alh-a-scaled-m-raw")]
SHOWN = {"saturated_share": "M's first layer: share of (unit, tuple) saturated",
         "saturated_units": "M's first layer: units saturated on every tuple",
         "embedding_mean_norm": "unit embeddings: 1 - norm of their mean (0: all equal)",
         "embedding_max_distance": "unit embeddings: largest distance",
         "localized_rms_to_mean": "localized h over a replay batch: rms distance to mean",
         "localized_max_distance": "localized h over a replay batch: largest distance",
         "adaptive_rms_to_mean": "h' along an evaluation episode: rms distance to mean",
         "adaptive_max_distance": "h' along an evaluation episode: largest distance",
         "adaptive_later_rms_to_mean": "h' after its first step (h_0 left): rms distance to mean",
         "adaptive_later_max_distance": "h' after its first step (h_0 left): largest distance",
         "h0_norm": "h_0: norm",
         "h0_angle_to_localized": "h_0: angle to the mean localized h (degrees)"}


def runs_of(root: Path, folder: str, agent: str) -> list[dict]:
    """The finished non-bias runs of ``agent`` in ``root / folder`` (load_results' dicts), [] when none."""
    path = root / folder
    return load_results(path).get((agent, "non-bias"), []) if path.is_dir() else []


def arrived(seeds: list[dict], limit: int = BUDGET) -> set[int]:
    """The seeds that arrive at 480 by ``limit`` (a run stopped on a non-finite loss has not arrived)."""
    return {r["seed"] for r in complete(seeds) if (a := arrival_step(r["near"])) is not None and a <= limit}


def rate(k: int, n: int) -> str:
    low, high = wilson_interval(k, n)
    return f"{k}/{n} [{low:.2f}, {high:.2f}]"


def family_w_table(arms: dict[str, list[dict]]) -> str:
    """Family W's six comparisons whose two arms both have runs, with the Holm-adjusted p over the six."""
    rows, ps = [], []
    for a, b, what in FAMILY_W:
        if not (arms.get(a) and arms.get(b)):
            continue
        ka, na, kb, nb = len(arrived(arms[a])), len(arms[a]), len(arrived(arms[b])), len(arms[b])
        ps.append(fisher_two_sided(ka, na, kb, nb))
        rows.append(f"| {LABELS[a]} | {LABELS[b]} | {what} | {rate(ka, na)} | {rate(kb, nb)} ")
    if not rows:
        return "No comparison of family W has runs of both its arms yet.\n"
    header = "| arm | against | what differs | arm arrived [95% Wilson] | other arrived | p (two-sided) | Holm |"
    footnote = (f"{len(rows)} of the {len(FAMILY_W)} comparisons of family W, planned before the runs; arrival by "
                f"{BUDGET // 1000}k; p: two-sided Fisher exact test; Holm: adjusted over the {len(rows)} here (a "
                "comparison holds where it is below 0.05).")
    return holm_table(header, rows, ps, footnote)


def planned_family_table(name: str, family, arms: dict[str, list[dict]]) -> str:
    """A planned family of arrival comparisons ((arm, against, 'one-sided' or 'two-sided', what differs)) whose two
    arms both have runs, Fisher exact as each says, with the Holm-adjusted p over those comparisons."""
    rows, ps = [], []
    for a, b, sides, what in family:
        if not (arms.get(a) and arms.get(b)):
            continue
        ka, na, kb, nb = len(arrived(arms[a])), len(arms[a]), len(arrived(arms[b])), len(arms[b])
        test = fisher_one_sided if sides == "one-sided" else fisher_two_sided
        ps.append(test(ka, na, kb, nb))
        seeds = sorted({r["seed"] for r in arms[a]})
        rows.append(f"| {LABELS[arm_agent(a)]} | {LABELS[arm_agent(b)]} | {what} | {seeds[0]}-{seeds[-1]} "
                    f"| {rate(ka, na)} | {rate(kb, nb)} | {sides} ")
    if not rows:
        return f"No comparison of family {name} has runs of both its arms yet.\n"
    header = "| arm | against | what differs | seeds | arm arrived [95% Wilson] | other arrived | test | p | Holm |"
    footnote = (f"{len(rows)} of the {len(family)} comparisons of family {name}, planned before the runs; arrival by "
                f"{BUDGET // 1000}k; p: Fisher exact test, as the test column says ('one-sided': the arm arrives more "
                f"often); Holm: adjusted over the {len(rows)} here (a comparison holds where it is below 0.05).")
    return holm_table(header, rows, ps, footnote)


def arm_agent(arm: str) -> str:
    """The agent an arm of a family runs (its LABELS key)."""
    return {**ARMS, **FRESH, **CONTROLS}[arm][1]


def confirmation_table(root: Path, arms: dict[str, list[dict]]) -> str:
    """Test C on the fresh seeds, and the pooled seeds as a description."""
    folder, arm, against = CONFIRM
    fresh = {name: runs_of(root, folder, name) for name in (arm, against)}
    if not (fresh[arm] and fresh[against]):
        return "The confirmation runs have not finished yet.\n"
    k, n = len(arrived(fresh[arm])), len(fresh[arm])
    kb, nb = len(arrived(fresh[against])), len(fresh[against])
    seeds = sorted({r["seed"] for r in fresh[arm]})
    lines = ["| seeds | arm | arrived [95% Wilson] | scaled TD3 arrived | p |", "|---|---|---|---|---|",
             f"| {seeds[0]}-{seeds[-1]} (test C) | {LABELS[arm]} | {rate(k, n)} | {rate(kb, nb)} "
             f"| one-sided {p_text(fisher_one_sided(k, n, kb, nb))} |"]
    pooled = {name: [*arms.get(name, []), *fresh[name]] for name in (arm, against)}
    kp, np_, kbp, nbp = (len(arrived(pooled[arm])), len(pooled[arm]), len(arrived(pooled[against])),
                         len(pooled[against]))
    lines.append(f"| all (description) | {LABELS[arm]} | {rate(kp, np_)} | {rate(kbp, nbp)} | – |")
    lines += ["", "Test C, planned before the runs: one one-sided Fisher exact test on the fresh seeds, 'ALH-a with M "
              f"raw arrives by {BUDGET // 1000}k more often than scaled TD3', at 0.05; the pooled row adds the "
              "committed seeds 1 to 30 and is no test."]
    return "\n".join(lines) + "\n"


def shared_table(arms: dict[str, list[dict]]) -> str:
    """For every pair of arms with runs on the same seeds: the arriving seeds of each and those they share."""
    lines = ["| arm | other | seeds | arm arrived | other arrived | both |", "|---|---|---|---|---|---|"]
    for a, b in itertools.combinations([name for name in ARMS if arms.get(name)], 2):
        seeds = {r["seed"] for r in arms[a]}
        if seeds != {r["seed"] for r in arms[b]}:
            continue
        sa, sb = arrived(arms[a]), arrived(arms[b])
        lines.append(f"| {LABELS[a]} | {LABELS[b]} | {len(seeds)} | {len(sa)} | {len(sb)} | {len(sa & sb)} |")
    return "\n".join(lines) + "\n\nA description: no test.\n"


def shown(measures: dict, name: str) -> float:
    """A measure as the table and figure show it: the embeddings' mean norm as its distance from 1."""
    return 1.0 - measures[name] if name == "embedding_mean_norm" else measures[name]


def measures_of(root: Path, folder: str, agent: str) -> list[dict]:
    """The hypothesis_measures.json of every finished run of ``agent`` in ``root / folder``, by seed."""
    return [json.loads((root / folder / f"{agent}__non-bias__seed{r['seed']}" / MEASURES).read_text())
            for r in runs_of(root, folder, agent)
            if (root / folder / f"{agent}__non-bias__seed{r['seed']}" / MEASURES).is_file()]


def values(measures: list[dict], name: str) -> np.ndarray:
    """A measure as shown, of the runs that recorded it."""
    return np.array([shown(m, name) for m in measures if name in m])


def measured_label(folder: str, agent: str) -> str:
    return f"{LABELS[agent]} ({'seeds 31-90' if folder == CONFIRM[0] else 'seeds 1-10'})"


def measures_table(measured: dict[tuple[str, str], list[dict]]) -> str:
    """Each measure (rows) of each measured arm (columns): median [min, max] over its seeds."""
    columns = [key for key in MEASURED if measured.get(key)]
    if not columns:
        return "No run with hypothesis measures has finished yet.\n"
    lines = ["| measure | " + " | ".join(f"{measured_label(*key)}, n = {len(measured[key])}" for key in columns)
             + " |", "|---|" + "---|" * len(columns)]
    for name, what in SHOWN.items():
        cells = []
        for key in columns:
            x = values(measured[key], name)
            n = "" if len(x) == len(measured[key]) else f" (n = {len(x)})"
            cells.append(f"{np.median(x):.3g} [{x.min():.3g}, {x.max():.3g}]{n}" if len(x) else "–")
        lines.append(f"| {what} | " + " | ".join(cells) + " |")
    lines += ["", "Median [min, max] over seeds, from each run's model at 50k and its last checkpoint's replay buffer "
              "(python -m experiments.case_study.measures); distances between vectors of d_H = 64. A cell over fewer "
              "seeds than its column says how many: the runs whose measures were written before that measure "
              "existed and whose model files are gone."]
    return "\n".join(lines) + "\n"


def draw_measures(measured: dict[tuple[str, str], list[dict]], path: Path) -> None:
    """One panel a measure: every seed's value, one column of points per measured arm."""
    columns = [key for key in MEASURED if measured.get(key)]
    rows, cols = panel_grid(len(SHOWN), max_columns=2)
    fig, axes = plt.subplots(rows, cols, figsize=(CASE_STUDY.width, 1.9 * rows), layout="constrained")
    rng = np.random.default_rng(0)  # horizontal jitter only, so that equal values stay visible
    for ax, (name, what) in zip(axes.flat, SHOWN.items(), strict=False):
        for i, key in enumerate(columns):
            x = values(measured[key], name)
            ax.plot(i + rng.uniform(-0.15, 0.15, len(x)), x, "o", ms=3, alpha=0.7)
        ax.set_xticks(range(len(columns)), [measured_label(*k).replace(" (", "\n(") for k in columns], fontsize=6)
        ax.set_title(what, fontsize=7)
        ax.tick_params(axis="y", labelsize=6)
    for ax in axes.flat[len(SHOWN):]:
        ax.set_visible(False)
    save_png(fig, path, CASE_STUDY)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m experiments.case_study.account", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results-root", type=Path, default=ROOT / "experiments" / "results")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                        help="the sections to write (default: all); 'measures' alone reads no arrival")
    opts = parser.parse_args(argv)
    if not opts.results_root.is_dir():  # an arm's folder may be missing while its grid runs, the root may not
        parser.error(f"there is no folder at {opts.results_root}; give the folder that holds the case study's results "
                     "folders (experiments/results)")
    arms = {name: runs_of(opts.results_root, folder, agent) for name, (folder, agent) in ARMS.items()}
    fresh = {name: runs_of(opts.results_root, folder, agent) for name, (folder, agent) in FRESH.items()}
    controls = {**arms, **{name: runs_of(opts.results_root, *where) for name, where in CONTROLS.items()}}
    measured = {key: measures_of(opts.results_root, *key) for key in MEASURED}
    sections = {"w": ("Family W: a plain agent given ALH's input width", lambda: family_w_table(arms)),
                "c": ("Test C: the best arm on fresh seeds", lambda: confirmation_table(opts.results_root, arms)),
                "shared": ("Arriving seeds that two arms share", lambda: shared_table(arms)),
                "measures": ("What the hypothesis carries", lambda: measures_table(measured)),
                "d": ("Test D: a constant h on test C's fresh seeds",
                      lambda: planned_family_table("D", FAMILY_D, fresh)),
                "b": ("Family B: the constant input taken apart",
                      lambda: "\n".join(planned_family_table(n, f, controls) for n, f in (("B", FAMILY_B),
                                                                                            ("BS", FAMILY_BS))))}
    write_report(opts.out / "account.md", "\n".join(f"## {sections[p][0]}\n\n{sections[p][1]()}" for p in opts.parts))
    drawn = "measures" in opts.parts and any(measured.values())
    if drawn:
        draw_measures(measured, opts.out / "hypothesis_measures.png")
    print(f"account.md{' and hypothesis_measures.png' if drawn else ''} in {opts.out}")


if __name__ == "__main__":
    main()
