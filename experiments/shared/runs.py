"""The one reader of run folders: which folders of a results folder hold finished runs, and the files a run leaves
there (eval.csv, done.json, eval_states.npz, value_curve.npz and value_curves.npz; its model file through the
script's public door, ``open_model``).

A run folder is named ``<a>__<b>__seed<k>``: ``<env id or dataset>__<variant or method>`` in a sweep
(experiments/sweep.py, a dataset id with '.' for '/'), ``<agent>__<scheme>`` in the case study
(experiments/case_study/run.py). Its done.json (runner.DONE) is written last, so a folder without it is still
running or was interrupted; runner.py, which writes it and skips finished runs by it, also reads it (read_done).
eval.csv is read by cleanrl_alh.plumbing.eval_csv, which defines it.
"""

from __future__ import annotations

import re
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cleanrl_alh.plumbing.eval_csv import EVAL_CSV, RETURN, SCORE, eval_columns, read_eval_csv
from experiments.shared.runner import DONE, read_done

__all__ = ["FOLDER", "finished_runs", "open_model", "read_done", "read_eval_arrays", "read_eval_states",
           "read_value_curves", "sweep_curves", "sweep_runs", "value_column"]

FOLDER = re.compile(r"^(?P<a>[^_]+(?:_[^_]+)*?)__(?P<b>[\w-]+)__seed(?P<seed>\d+)$")


def finished_runs(results: Path) -> list[tuple[Path, str, str, int]]:
    """(folder, the two parts of its name, seed) of every finished run folder of ``results``, by name."""
    if not results.is_dir():
        raise SystemExit(f"error: there is no results folder at {results}; give the folder that experiments.sweep or "
                         "experiments.case_study.run wrote its runs into")
    found = []
    for folder in sorted(results.iterdir()):
        match = FOLDER.match(folder.name)
        if match and (folder / DONE).is_file():
            found.append((folder, match["a"], match["b"], int(match["seed"])))
    return found


def value_column(results: Path) -> str:
    """score_mean when every finished sweep run has normalised scores, else mean: one table never mixes the two."""
    return SCORE if all(SCORE in eval_columns(f / EVAL_CSV) for f, *_ in sweep_runs(results)) else RETURN


def sweep_runs(results: Path) -> list[tuple[Path, str, str, int]]:
    """finished_runs of a sweep that have their eval.csv at the top of the folder, where sweep.py copies it."""
    return [run for run in finished_runs(results) if (run[0] / EVAL_CSV).is_file()]


def sweep_curves(results: Path, column: str | None = None) -> dict[str, dict[str, dict[int, tuple]]]:
    """{env or dataset: {variant: {seed: (steps, values)}}} of every finished sweep run; values are eval.csv's
    ``column`` (default: value_column's choice, i.e. mean returns for online runs); {} for none."""
    column = column or value_column(results)
    runs: dict = defaultdict(lambda: defaultdict(dict))
    for folder, env, variant, seed in sweep_runs(results):
        runs[env][variant][seed] = read_eval_csv(folder / EVAL_CSV, column)
    return runs


def read_eval_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of an eval_states.npz, read once: an npz archive decompresses an array again at each lookup,
    so readers that look at one file several times share this."""
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


def read_eval_states(source: Path | dict[str, np.ndarray], what: str = "") -> dict[int, np.ndarray]:
    """{evaluation step: every state visited by that evaluation's episodes, flattened}; ``what`` = "actions" or
    "h_norms": the executed actions or the norms of h' instead (runs that saved them), or {} for a run without.
    ``source``: an eval_states.npz, or its arrays (read_eval_arrays)."""
    data = source if isinstance(source, dict) else read_eval_arrays(source)
    per_step = defaultdict(list)
    # keys step{k}_episode{i} hold an episode's states, step{k}_episode{i}_{what} its actions or h' norms
    pattern = re.compile(r"step(\d+)_episode\d+" + (f"_{what}" if what else ""))
    for key, array in data.items():
        if match := pattern.fullmatch(key):
            per_step[int(match.group(1))].append(array.reshape(-1))
    return {step: np.concatenate(parts) for step, parts in sorted(per_step.items())}


def read_state_actions(source: Path | dict[str, np.ndarray],
                       from_states: Callable[[np.ndarray], np.ndarray] | None = None
                       ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """{evaluation step: (states, actions)}, each action beside the state it was chosen in (every episode's states
    but its last), of the runs that saved actions (--save-eval-states since it keeps them); {} for the others. With
    ``from_states``, an episode without saved actions (of two states or more) gets ``from_states(its states)``: the
    actions recovered from the states, where the environment allows it. ``source`` as for read_eval_states."""
    data = source if isinstance(source, dict) else read_eval_arrays(source)
    per_step = defaultdict(lambda: ([], []))
    for key, episode in data.items():
        if not (match := re.fullmatch(r"step(\d+)_episode\d+", key)):
            continue
        if f"{key}_actions" in data:
            actions = data[f"{key}_actions"].reshape(-1)
        elif from_states is not None and len(episode) > 1:
            actions = from_states(episode)
        else:
            continue
        states, kept = per_step[int(match.group(1))]
        states.append(episode[:-1].reshape(-1))
        kept.append(actions)
    return {step: (np.concatenate(s), np.concatenate(a)) for step, (s, a) in sorted(per_step.items())}


def read_value_curves(folder: Path, last_step: int) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """(grid, {step: normalised value curve}): every evaluation's curve from value_curves.npz (runs with
    --save-value-curves), else the end-of-training curve of value_curve.npz at the run's last step."""
    if (folder / "value_curves.npz").is_file():
        with np.load(folder / "value_curves.npz") as v:
            return v["grid"], dict(zip(v["steps"].tolist(), v["normalised"], strict=True))
    with np.load(folder / "value_curve.npz") as v:
        return v["grid"], {last_step: v["normalised"]}


def open_model(path: Path, **flags):
    """A run's model file opened through the public door of the script that wrote it, its ``load_model`` (read once:
    the file's flags, with ``flags`` replacing some, its networks, hypothesis source and input maps, on the CPU; a
    ``cleanrl_alh.plumbing.model_files.ModelFile``). The script's name is the file's own."""
    import importlib

    from cleanrl_alh.plumbing.model_files import read_model_file

    entries = read_model_file(str(path))
    script = importlib.import_module(f"cleanrl_alh.{entries['script']}")
    return script.load_model((str(path), entries), "cpu", **flags)
