"""results.md of the case study: arrival at s = 480 per seed and as rates over seeds (Wilson intervals, Fisher
exact tests against the plain learner and, where the authors ran the agent, against their runs), the same agent
on raw and on scaled states, fixed-step returns, where the evaluation states and the value curves' peaks are at
the end, per-seed tables and the time per run."""

from __future__ import annotations

import numpy as np

from experiments.case_study.run import (
    BASE_AGENTS,
    SCHEMES,
    at_other_scale,
    hypothesis_input_scale,
    input_scale,
    plain_agent,
)
from experiments.case_study.runs import (
    ARRIVAL_FRACTION,
    LABELS,
    LOCAL_BAND,
    NEAR_BAND,
    arrival_step,
    arrivals_by,
    at_maximum_at_the_end,
    budget,
    common_steps,
    complete,
    fraction_near_maximum,
    in_band,
    present,
    value_at,
)
from experiments.shared.authors_runs import CASE_STUDY_STEPS, SOURCE
from experiments.shared.provenance import provenance_table
from experiments.shared.stats import fisher_one_sided, fisher_two_sided, holm_table, wilson_interval

SUMMARY_FRACTIONS = (0.5, 0.75, 1.0)  # fixed-step table: these fractions of the last common evaluation step
VALUE_PEAK_STEPS = (50_000, 100_000)  # where the value-peak table compares ours with the authors' runs


def summary_steps(steps: list[int], fractions=SUMMARY_FRACTIONS) -> list[int]:
    """The evaluation steps nearest to the given fractions of the last one, so that the fixed-step
    table follows the budget of the data (100k or the paper's 2M) instead of naming steps."""
    last = steps[-1]
    return sorted({min(steps, key=lambda s: abs(s - q * last)) for q in fractions})


def mean_std(values) -> str:
    """A cell "mean ± std" of ``values`` (std with ddof = 0), two decimals."""
    return f"{np.mean(values):.2f} ± {np.std(values):.2f}"


def arrival_cell(arrival: int | None, limit: int | None = None, run: dict | None = None) -> str:
    """'never', the step, or the step in parentheses when it comes after ``limit`` (the authors' runs
    arriving after our budget); with ``run``: 'stopped at N' for a run that stopped on a non-finite loss, and
    the step starred when the run is no longer at 480 at its last evaluation."""
    if run is not None and run.get("stopped") is not None:
        return f"stopped at {run['stopped']}"
    if arrival is None:
        return "never"
    if limit is not None and arrival > limit:
        return f"({arrival})"
    return f"{arrival}*" if run is not None and not at_maximum_at_the_end(run) else str(arrival)


def arrival_table(runs, authors=None) -> str:
    """One row per scheme and agent, one column per seed; the authors' runs (their seeds 0 to 9 in the columns
    of our seeds 1 to 10) in a row of their own under ours."""
    seeds = sorted({r["seed"] for group in runs.values() for r in group})
    limit = budget(runs)
    lines = ["| scheme | agent | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|---|---|" + "---|" * len(seeds)]
    for scheme, agent in present(runs):
        by_seed = {r["seed"]: r for r in runs[(agent, scheme)]}
        cells = ["" if s not in by_seed else arrival_cell(arrival_step(by_seed[s]["near"]), run=by_seed[s])
                 for s in seeds]
        lines.append(f"| {scheme} | {LABELS[agent]} | " + " | ".join(cells) + " |")
        if authors and (agent, scheme) in authors:
            cells = [arrival_cell(arrival_step(r["near"]), limit) for r in authors[(agent, scheme)]]
            cells = (cells + [""] * len(seeds))[:len(seeds)]
            lines.append(f"| {scheme} | {LABELS[agent]} (authors) | " + " | ".join(cells) + " |")
    lines += ["", f"Arrival step of each run: the first evaluation step at which at least {ARRIVAL_FRACTION:g} of "
              f"all states visited by that evaluation's episodes (starts from U(0, 600)) lie near s = 480, in "
              f"[{NEAR_BAND[0]:.2f}, {NEAR_BAND[1]:.2f}) (the authors' histogram bins whose centres lie within 30 "
              "of 480); starred: no longer at 480 at the run's last evaluation. 'never': not within the run's "
              "budget; 'stopped at N': the run stopped on a non-finite loss at step N (counted as not arrived); "
              "blank: no finished run (not run, or still running)."]
    if authors:
        lines.append(f"Rows '(authors)': the authors' published runs ({SOURCE}), their seeds 0 to 9 in the columns "
                     f"of seeds 1 to 10, over their 2M steps; in parentheses: arrivals after our budget ({limit} "
                     "steps); 'never': not within 2M steps.")
    return "\n".join(lines) + "\n"


def rates_table(runs) -> str:
    """Per scheme and agent: the seeds that arrived at 480, the rate with its Wilson interval, Fisher exact tests
    against the plain learner, the median arrival step and the seeds still at 480 at the end."""
    lines = ["| scheme | agent | seeds | last step | arrived | rate | 95% Wilson interval | p vs plain "
             "| p vs plain (two-sided) | median arrival step | at 480 at the last step |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    arrived = {key: arrivals_by(seeds) for key, seeds in runs.items()}
    for scheme, agent in present(runs):
        seeds, arrivals = runs[(agent, scheme)], arrived[(agent, scheme)]
        staying = sum(at_maximum_at_the_end(r) for r in seeds)
        stopped = len(seeds) - len(complete(seeds))
        low, high = wilson_interval(len(arrivals), len(seeds))
        base = (plain_agent(agent), scheme)
        counts = (len(arrivals), len(seeds), len(arrived[base]), len(runs[base])) if base in runs else None
        p, p_both = (("–", "–") if agent == base[0] or counts is None
                     else (f"{fisher_one_sided(*counts):.3f}", f"{fisher_two_sided(*counts):.3f}"))
        median = f"{np.median(arrivals):.0f}" if arrivals else "–"
        n = f"{len(seeds)}" + (f" ({stopped} stopped)" if stopped else "")
        lines.append(f"| {scheme} | {LABELS[agent]} | {n} | {common_steps(complete(seeds) or seeds)[-1]} "
                     f"| {len(arrivals)} | {len(arrivals) / len(seeds):.2f} | [{low:.2f}, {high:.2f}] "
                     f"| {p} | {p_both} | {median} | {staying} |")
    lines += ["", "'arrived': seeds with an arrival step (table above) within their budget; 'rate': arrived / seeds, "
              "with its 95% Wilson score interval (no continuity correction); 'p vs plain': one-sided Fisher exact "
              "test that the agent arrives more often than the plain learner (TD3, or SAC for the SAC agents) under "
              "the same scheme and input scale (small: unlikely by chance), and the two-sided test that the two rates "
              "differ (small also when the plain learner arrives more often); 'median arrival step': over the seeds "
              "that arrived only; 'at 480 at the last step': seeds whose last evaluation still meets the arrival "
              "criterion; 'stopped': seeds that stopped on a non-finite loss, counted as not arrived."]
    return "\n".join(lines) + "\n"


def rate_cell(k: int, n: int) -> str:
    """A cell "k/n = rate [95% Wilson interval]"."""
    low, high = wilson_interval(k, n)
    return f"{k}/{n} = {k / n:.2f} [{low:.2f}, {high:.2f}]"


def authors_rates_table(runs, authors) -> str:
    """Our arrival rate against the authors' at our budget (same steps, same criterion), their rate over their
    2M steps, and a two-sided Fisher exact test of whether our rate and theirs differ."""
    limit = budget(runs)
    lines = [f"| scheme | agent | ours by {limit} | authors by {limit} | p (ours vs authors) "
             f"| authors by {CASE_STUDY_STEPS} |", "|---|---|---|---|---|---|"]
    for scheme, agent in present(runs):
        if (agent, scheme) not in authors:
            continue
        ours, theirs = runs[(agent, scheme)], authors[(agent, scheme)]
        k, n = len(arrivals_by(ours, limit)), len(ours)
        k_a, n_a = len(arrivals_by(theirs, limit)), len(theirs)
        lines.append(f"| {scheme} | {LABELS[agent]} | {rate_cell(k, n)} | {rate_cell(k_a, n_a)} "
                     f"| {fisher_two_sided(k, n, k_a, n_a):.3f} | {rate_cell(len(arrivals_by(theirs)), n_a)} |")
    lines += ["", "Arrived seeds / seeds = rate [95% Wilson interval], by the given step; 'p (ours vs authors)': "
              "two-sided Fisher exact test that the two rates at our budget differ (small: unlikely by chance). "
              f"Authors: {SOURCE}, 10 seeds x 2M steps."]
    return "\n".join(lines) + "\n"


def scale_table(runs) -> str:
    """Each agent at its two input scales (raw states, and bounded dimensions scaled onto [-1, 1]): the arrival
    rates side by side, a one-sided Fisher exact test that the scaled one arrives more often, and a two-sided one."""
    lines = ["| scheme | agent | raw | scaled | p (scaled arrives more often) | p (two-sided) |",
             "|---|---|---|---|---|---|"]
    for scheme, agent in present(runs):
        other = at_other_scale(agent)
        if input_scale(agent) != "raw" or (other, scheme) not in runs:
            continue
        raw, scaled = runs[(agent, scheme)], runs[(other, scheme)]
        k_r, k_s = len(arrivals_by(raw)), len(arrivals_by(scaled))
        name = agent if agent in BASE_AGENTS else other
        lines.append(f"| {scheme} | {LABELS[name]} | {rate_cell(k_r, len(raw))} | {rate_cell(k_s, len(scaled))} "
                     f"| {fisher_one_sided(k_s, len(scaled), k_r, len(raw)):.3f} "
                     f"| {fisher_two_sided(k_s, len(scaled), k_r, len(raw)):.3f} |")
    lines += ["", "Arrived seeds / seeds = rate [95% Wilson interval] over each run's budget (runs that stopped on "
              "a non-finite loss count as not arrived); 'raw': the networks and the hypothesis model saw s in "
              "[0, 600], 'scaled': s mapped onto [-1, 1] (--scale-bounded-obs), everything else the same."]
    return "\n".join(lines) + "\n"


def per_seed_table(runs, scheme: str) -> str:
    """Rows seeds, columns agents: each run's arrival step, return and value-curve peak at its last evaluation."""
    agents = [agent for s, agent in present(runs) if s == scheme]
    by_run = {(agent, r["seed"]): r for agent in agents for r in runs[(agent, scheme)]}
    seeds = sorted({seed for _, seed in by_run})
    lines = ["| seed | " + " | ".join(LABELS[a] for a in agents) + " |", "|---|" + "---|" * len(agents)]
    for seed in seeds:
        cells = []
        for agent in agents:
            run = by_run.get((agent, seed))
            if run is None:
                cells.append("")
                continue
            last = int(run["steps"][-1])
            peak = run["value_peak"].get(last)
            cells.append(f"{arrival_cell(arrival_step(run['near']), run=run)}; {run['returns'][-1]:.1f}; "
                         + ("–" if peak is None else f"{peak:.0f}"))
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    lines += ["", "Each cell: arrival step (as in the arrival table: starred when no longer at 480 at the last "
              "evaluation); mean evaluation return at the run's last evaluation; state where its value curve peaks "
              "there ('–': no curve at that step)."]
    return "\n".join(lines) + "\n"


def fixed_step_table(runs, authors=None) -> str:
    """Mean ± std over seeds of the return and of the near-480 fraction at the summary_steps of the budget, the
    authors' runs at the same steps beside ours where they evaluated there."""
    picks = summary_steps(common_steps(complete([r for group in runs.values() for r in group])))
    lines = ["| scheme | agent | seeds | " + " | ".join(f"return @ {s}" for s in picks) + " | "
             + " | ".join(f"near 480 @ {s}" for s in picks) + " |",
             "|---|---|---|" + "---|" * (2 * len(picks))]
    # the authors evaluated every 5000 steps: a folder evaluated elsewhere gets no rows of theirs
    authors = authors if authors and all(set(picks) <= set(r["near"]) for g in authors.values() for r in g) else None
    sources = [("", runs)] + ([(" (authors)", authors)] if authors else [])
    for scheme, agent in present(runs):
        for suffix, group in sources:
            if (agent, scheme) not in group:
                continue
            seeds = complete(group[(agent, scheme)])
            if not seeds:
                continue
            cells = [mean_std([value_at(r, step, key) for r in seeds]) for key in ("returns", "near") for step in picks]
            lines.append(f"| {scheme} | {LABELS[agent]}{suffix} | {len(seeds)} | " + " | ".join(cells) + " |")
    lines += ["", "'return': mean evaluation return (10 episodes from U(0, 600)); 'near 480': fraction of "
              f"evaluation states in [{NEAR_BAND[0]:.2f}, {NEAR_BAND[1]:.2f}); both mean ± std over seeds, at the "
              f"evaluation steps nearest to {', '.join(f'{q:g}' for q in SUMMARY_FRACTIONS)} of the last step all "
              "runs share; runs that stopped on a non-finite loss are left out (they have no evaluation there)."
              + (f" Rows '(authors)': their runs ({SOURCE}) at the same steps." if authors else "")]
    return "\n".join(lines) + "\n"


def location_table(runs) -> str:
    """Where our runs' evaluation states are at the last step all runs share: near the global maximum (480), near
    the local one (240, the same band around it), elsewhere; and the seeds with at least half of them at each
    maximum. A run that never reaches 480 may still have learned the local maximum, which the return hides."""
    step = budget(runs)
    lines = [f"| scheme | agent | seeds | near 480 @ {step} | near 240 @ {step} | elsewhere @ {step} "
             "| seeds mostly near 480 | seeds mostly near 240 |", "|---|---|---|---|---|---|---|---|"]
    for scheme, agent in present(runs):
        seeds = complete(runs[(agent, scheme)])
        if not seeds:
            continue
        near = [r["near"][step] for r in seeds]
        local = [fraction_near_maximum(r["states"][step], LOCAL_BAND) for r in seeds]
        elsewhere = [float(np.mean(~in_band(r["states"][step], NEAR_BAND) & ~in_band(r["states"][step], LOCAL_BAND)))
                     for r in seeds]
        mostly = [sum(f >= ARRIVAL_FRACTION for f in fractions) for fractions in (near, local)]
        lines.append(f"| {scheme} | {LABELS[agent]} | {len(seeds)} | {mean_std(near)} | {mean_std(local)} "
                     f"| {mean_std(elsewhere)} | {mostly[0]} | {mostly[1]} |")
    lines += ["", f"Fractions of the evaluation states (10 episodes from U(0, 600)) near 480, in [{NEAR_BAND[0]:.2f}, "
              f"{NEAR_BAND[1]:.2f}), near 240, in [{LOCAL_BAND[0]:.2f}, {LOCAL_BAND[1]:.2f}) (the authors' histogram "
              "bins whose centres lie within 30 of each maximum), and elsewhere: mean ± std over seeds; 'mostly': at "
              f"least {ARRIVAL_FRACTION:g} of them there. Runs that stopped on a non-finite loss are left out."]
    return "\n".join(lines) + "\n"


def peak_cell(peaks: list[float]) -> str:
    """A cell "median [min–max], k/n near 480" of the states where the seeds' value curves peak."""
    near = int(in_band(np.asarray(peaks), NEAR_BAND).sum())
    return f"{np.median(peaks):.0f} [{min(peaks):.0f}–{max(peaks):.0f}], {near}/{len(peaks)} near 480"


def value_peak_table(runs, authors=None, steps=VALUE_PEAK_STEPS) -> str:
    """Where each group's value curve peaks at the given steps: the median state of the maximum over seeds,
    its range, and how many seeds peak near 480; the authors' runs beside ours."""
    have = {step for group in runs.values() for r in group for step in r["values"]}
    steps = [s for s in steps if s in have] or [budget(runs)]  # a short grid: its last step
    sources = [("ours", runs)] + ([("authors", authors)] if authors else [])
    lines = ["| scheme | agent | runs | " + " | ".join(f"peak @ {s}" for s in steps) + " |",
             "|---|---|---|" + "---|" * len(steps)]
    for scheme, agent in present(runs):
        for name, group in sources:
            seeds = group.get((agent, scheme), [])
            cells = []
            for step in steps:
                peaks = [r["value_peak"][step] for r in seeds if step in r["value_peak"]]
                cells.append(peak_cell(peaks) if peaks else "–")
            if seeds and any(c != "–" for c in cells):
                lines.append(f"| {scheme} | {LABELS[agent]} | {name} | " + " | ".join(cells) + " |")
    lines += ["", "State s where the min-max normalised value curve (the mean of min(Q1, Q2) over the two unit "
              "steps that land on s; ALH critics given the h' left by the evaluation) is largest: median over the "
              "seeds that have a curve at that step [min–max], and the seeds whose peak lies near 480. Our runs have "
              "a curve at every evaluation when they ran with --save-value-curves, else only at their last step; "
              "'–': no run of the group has one there."]
    return "\n".join(lines) + "\n"


# The comparisons the controls were run for, each between two agents that differ in one thing: (agent, agent, what
# differs). Their p values are reported together, with Holm's adjustment over the family.
PLANNED = [
    ("alh-g-scaled-m-raw", "alh-g-scaled", "M's input (raw against scaled), scaled networks"),
    ("alh-a-scaled-m-raw", "alh-a-scaled", "M's input (raw against scaled), scaled networks"),
    ("alh-a-m-scaled", "alh-a", "M's input (scaled against raw), raw networks"),
    ("alh-g-scaled-m-raw", "alh-g", "the networks' input (scaled against raw), M raw"),
    ("alh-a-scaled-m-raw", "alh-a", "the networks' input (scaled against raw), M raw"),
    ("alh-a-m-scaled", "alh-a-scaled", "the networks' input (raw against scaled), M scaled"),
    ("alh-g-scaled-m-raw", "td3-scaled", "a hypothesis from M on raw states, or none (scaled networks)"),
    ("alh-a-scaled-m-raw", "td3-scaled", "a hypothesis from M on raw states, or none (scaled networks)"),
    ("alh-g-no-localization-no-adaptation", "alh-g", "the hypothesis' content (none, raw)"),
    ("alh-g-no-localization-no-adaptation", "td3", "a hypothesis input without content, or none (raw)"),
    ("alh-g-no-localization-no-adaptation-scaled", "alh-g-scaled", "the hypothesis' content (none, scaled)"),
    ("alh-g-no-localization-no-adaptation-scaled", "td3-scaled", "a hypothesis input without content, or none "
     "(scaled)"),
    ("alh-a-no-adaptation-scaled", "alh-a-scaled", "evaluation with h_0 fixed, or adapting (the same training)"),
]


def mostly_at(run, step: int, band) -> bool:
    """Whether at least ARRIVAL_FRACTION of a run's evaluation states at ``step`` lie in ``band``."""
    return fraction_near_maximum(run["states"][step], band) >= ARRIVAL_FRACTION


def arms_table(runs, scheme: str = "non-bias") -> str:
    """Every agent of ``scheme`` in one table: its networks' and its hypothesis model's input, the seeds that
    arrived at 480 by the budget [Wilson 95%], those still there and those mostly at 240 at the budget, the
    return there and where the value curves peak."""
    step = budget(runs)
    lines = [f"| agent | networks' input | M's input | arrived by {step // 1000}k [95% Wilson] | at 480 @ "
             f"{step // 1000}k | mostly at 240 @ {step // 1000}k | return @ {step // 1000}k | value peak @ "
             f"{step // 1000}k |", "|---|---|---|---|---|---|---|---|"]
    for sch, agent in present(runs):
        if sch != scheme:
            continue
        seeds = runs[(agent, scheme)]
        done = complete(seeds)
        m_input = hypothesis_input_scale(agent) if "alh" in agent else "–"  # the plain learners have no M
        at_480 = sum(mostly_at(r, step, NEAR_BAND) for r in done)
        at_240 = sum(mostly_at(r, step, LOCAL_BAND) for r in done)
        peaks = [r["value_peak"][step] for r in done if step in r["value_peak"]]
        lines.append(f"| {LABELS[agent]} | {input_scale(agent)} | {m_input} "
                     f"| {rate_cell(len(arrivals_by(seeds, step)), len(seeds))} | {at_480} | {at_240} "
                     f"| {mean_std([value_at(r, step, 'returns') for r in done])} "
                     f"| {peak_cell(peaks) if peaks else '–'} |")
    lines += ["", "Arrived seeds / seeds = rate [95% Wilson score interval, no continuity correction: its coverage "
              "stays near 95% at 20 and 30 seeds, also at rates of 0 or 1, where the normal interval collapses]; "
              f"'at 480', 'mostly at 240': seeds with at least {ARRIVAL_FRACTION:g} of their evaluation states in the "
              "band around that maximum at the budget; return: mean ± std over seeds (ddof 0); value peak: "
              "median [min–max] of the s where each seed's normalised value curve peaks, and the seeds that peak "
              "near 480. Runs that stopped on a non-finite loss count as not arrived and are left out of the "
              "other columns."]
    return "\n".join(lines) + "\n"


def planned_table(runs, scheme: str = "non-bias") -> str:
    """The planned comparisons (PLANNED) whose two agents both ran: their arrival rates by the budget, the two-sided
    Fisher exact p and the p adjusted by Holm's method over the comparisons made."""
    step = budget(runs)
    made = [(a, b, what) for a, b, what in PLANNED if (a, scheme) in runs and (b, scheme) in runs]
    if not made:
        return "None of the planned comparisons has both of its agents here.\n"
    rows, ps = [], []
    for a, b, what in made:
        ka, na = len(arrivals_by(runs[(a, scheme)], step)), len(runs[(a, scheme)])
        kb, nb = len(arrivals_by(runs[(b, scheme)], step)), len(runs[(b, scheme)])
        ps.append(fisher_two_sided(ka, na, kb, nb))
        rows.append(f"| {LABELS[a]} | {LABELS[b]} | {what} | {rate_cell(ka, na)} | {rate_cell(kb, nb)} ")
    footnote = (f"{len(made)} of the {len(PLANNED)} comparisons planned before the control runs (each pair "
                f"differs in one thing, named; the others lack an agent here); arrivals by {step}; p: two-sided Fisher "
                f"exact test that the two rates differ, exact at any number of seeds; Holm: the p adjusted by Holm's "
                f"method over the {len(made)} comparisons here, a comparison holding over the family where it is "
                "below 0.05.")
    return holm_table("| agent | against | what differs | agent arrived | other arrived | p (two-sided) | Holm |", rows,
                      ps, footnote)


def origins_table(runs) -> str:
    """Where the runs came from, per agent and scheme (shared.provenance)."""
    groups = [([scheme, LABELS[agent]], [run["origin"] for run in runs[(agent, scheme)]])
              for scheme, agent in present(runs)]
    return provenance_table(["scheme", "agent"], groups)


def time_table(runs) -> str:
    """Wall time per run from done.json; a run finished by a resumed invocation has only its last
    part timed, so it is left out of the times (counted in 'resumed')."""
    lines = ["| scheme | agent | runs | resumed | median wall time (s) | min–max (s) | sum (CPU-min) |",
             "|---|---|---|---|---|---|---|"]
    for scheme, agent in present(runs):
        seeds = runs[(agent, scheme)]
        walls = [r["wall_s"] for r in seeds if r["wall_s"] is not None]
        cells = ([f"{np.median(walls):.0f}", f"{min(walls):.0f}–{max(walls):.0f}", f"{sum(walls) / 60:.1f}"]
                 if walls else ["–", "–", "–"])
        counts = f"{len(seeds)} | {len(seeds) - len(walls)}"
        lines.append(f"| {scheme} | {LABELS[agent]} | {counts} | " + " | ".join(cells) + " |")
    lines += ["", "Wall time of each run's process as experiments/case_study.py measured it (done.json), on the "
              "machine that ran it, with the runner's --jobs runs at a time; 'resumed': runs finished by an invocation "
              "that resumed a checkpoint, whose time covers only that part and is left out."]
    return "\n".join(lines) + "\n"


def results_markdown(runs, authors=None) -> str:
    """Every table of results.md; ``authors`` (authors_runs.case_study_runs()) adds their runs beside ours."""
    authors = {key: seeds for key, seeds in (authors or {}).items() if key in runs} or None
    sections = [("Arrival at s = 480, per seed", arrival_table(runs, authors)),
                ("Arrival rate over seeds", rates_table(runs))]
    if authors:
        sections.append(("Arrival rate: ours against the authors' runs", authors_rates_table(runs, authors)))
    if any(input_scale(agent) == "raw" and (at_other_scale(agent), scheme) in runs for scheme, agent in present(runs)):
        sections.append(("Input scale: the same agent on raw and on scaled states", scale_table(runs)))
    if any(a in {x for pair in PLANNED for x in pair[:2]} - {"td3", "alh-g", "alh-a", "td3-scaled", "alh-g-scaled",
                                                             "alh-a-scaled"} for _, a in present(runs)):
        sections += [("Every agent, non-bias scheme", arms_table(runs)),
                     ("The planned comparisons", planned_table(runs))]
    sections += [("Return and time near s = 480 at fixed steps", fixed_step_table(runs, authors)),
                 ("Where the evaluation states are at the end", location_table(runs)),
                 ("Where the value curve peaks", value_peak_table(runs, authors)),
                 *[(f"Per seed, {scheme} scheme", per_seed_table(runs, scheme))
                   for scheme in SCHEMES if any(s == scheme for s, _ in present(runs))],
                 ("Time per run", time_table(runs)),
                 ("Where the runs came from", origins_table(runs))]
    return "\n".join(f"## {title}\n\n{table}" for title, table in sections)

