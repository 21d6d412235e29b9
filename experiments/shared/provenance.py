"""Where a report's runs came from: the code revision, CPU and library versions of each invocation that trained
each run (shared.runner records them in done.json and parts.json), one table row per group of runs."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from experiments.shared.runs import read_done, sweep_runs

LIBRARIES = ("torch", "gymnasium", "mujoco", "numpy")
FOOTNOTE = ("From each run's done.json (experiments/shared/runner.py writes it; runs from before it recorded where "
            "they came from have none): the commit of the runner's checkout, whether its tracked files outside "
            "experiments/results differed from it, the CPU's model name and the library versions, for each "
            "invocation that trained the run; of a run resumed from a checkpoint (counted in brackets), every "
            "invocation's where parts.json recorded them, else the last one's.")


def origin(done: dict) -> tuple[list[dict], bool]:
    """(the provenance of each invocation that trained a finished run, first to last, whether it was resumed):
    done.json's ``parts`` for a resumed run that recorded them, else its ``provenance``; [] for a run from before
    either was recorded."""
    return done.get("parts") or ([done["provenance"]] if done.get("provenance") else []), bool(done.get("resumed"))


def revision(part: dict) -> str:
    """A part's commit, short, marked where its tree differed from it ('?' outside a git checkout)."""
    return (part["commit"][:7] if part.get("commit") else "?") + ("" if part.get("clean") else " (changed tree)")


def provenance_table(labels: list[str], groups: list[tuple[list[str], list[tuple[list[dict], bool]]]]) -> str:
    """A markdown table: for each group (its ``labels`` cells, and the origin of each of its runs) the number of
    runs and of those resumed, the code revisions, CPUs and library versions of their parts, then FOOTNOTE."""
    columns = [*labels, "runs", "code revision", "CPU", ", ".join(LIBRARIES)]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for cells, runs in groups:
        parts = [p for run, _ in runs for p in run]
        missing = sum(not run for run, _ in runs)
        resumed = sum(was_resumed for _, was_resumed in runs)
        revisions = sorted({revision(p) for p in parts})
        cpus = sorted({p.get("cpu") or "?" for p in parts})
        versions = sorted({", ".join(str(p.get(k)) for k in LIBRARIES) for p in parts})
        note = f"; {missing} not recorded" if missing and parts else ("not recorded" if missing else "")
        count = f"{len(runs)}" + (f" ({resumed} resumed)" if resumed else "")
        lines.append(f"| {' | '.join(cells)} | {count} | {', '.join(revisions)}{note} | {', '.join(cpus) or '–'} "
                     f"| {'; '.join(versions) or '–'} |")
    return "\n".join([*lines, "", FOOTNOTE]) + "\n"


def sweep_provenance_table(results: Path, labels: list[str]) -> str:
    """provenance_table of a sweep's finished runs, one row per (task or dataset, variant or method)."""
    groups = defaultdict(list)
    for folder, a, b, _ in sweep_runs(results):
        groups[(a, b)].append(origin(read_done(folder)))
    return provenance_table(labels, [([a, b], runs) for (a, b), runs in sorted(groups.items())])
