"""The case-study runs as both of its reports (report.py, figures.py) read them: one dict per
seed, what "near the global maximum" and "arrival at 480" mean, and the agents' names in tables and figures."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from cleanrl_alh.plumbing.eval_csv import EVAL_CSV, read_eval_csv
from envs import GLOBAL_MAXIMUM, LOCAL_MAXIMUM
from experiments.case_study.run import AGENTS, SCHEMES
from experiments.shared.provenance import origin
from experiments.shared.runs import (
    finished_runs,
    read_done,
    read_eval_arrays,
    read_eval_states,
    read_state_actions,
    read_value_curves,
)

LABELS = {"td3": "TD3", "alh-g": "ALH-g", "alh-a": "ALH-a", "sac": "SAC", "sac-alh-g": "SAC ALH-g",
          "sac-alh-a": "SAC ALH-a", "td3-scaled": "TD3 scaled", "alh-g-scaled": "ALH-g scaled",
          "alh-a-scaled": "ALH-a scaled", "sac-raw": "SAC raw", "sac-alh-g-raw": "SAC ALH-g raw",
          "sac-alh-a-raw": "SAC ALH-a raw", "alh-g-no-localization-no-adaptation": "ALH-g no content",
          "alh-g-no-localization-no-adaptation-scaled": "ALH-g no content scaled",
          "alh-a-no-adaptation": "ALH-a fixed h0", "alh-a-no-adaptation-scaled": "ALH-a fixed h0 scaled",
          "alh-g-scaled-m-raw": "ALH-g scaled, M raw", "alh-a-scaled-m-raw": "ALH-a scaled, M raw",
          "alh-a-m-scaled": "ALH-a, M scaled", "td3-zero-h": "TD3, h = 0", "td3-constant-h": "TD3, constant h",
          "td3-zero-h-scaled": "TD3, h = 0, scaled", "td3-constant-h-scaled": "TD3, constant h, scaled",
          "td3-start-only": "TD3, start-only", "td3-bias-step": "TD3, bias-step",
          "td3-start-only-scaled": "TD3, start-only, scaled", "td3-bias-step-scaled": "TD3, bias-step, scaled"}
# "Near the global maximum": the band of the authors' state histograms (99 bins over [-10, 610]) whose bin
# centres lie within 30 of 480, i.e. s in [447.17, 509.80), so that our fractions and those of the authors'
# published runs mean the same thing.
AUTHORS_BIN_EDGES = np.linspace(-10.0, 610.0, 100)


def _authors_band(centre: float) -> tuple[float, float]:
    """The edges of the authors' histogram bins whose centres lie within 30 of ``centre``."""
    centres = (AUTHORS_BIN_EDGES[:-1] + AUTHORS_BIN_EDGES[1:]) / 2
    inside = np.flatnonzero(np.abs(centres - centre) <= 30.0)
    return float(AUTHORS_BIN_EDGES[inside[0]]), float(AUTHORS_BIN_EDGES[inside[-1] + 1])


NEAR_BAND = _authors_band(GLOBAL_MAXIMUM)
LOCAL_BAND = _authors_band(LOCAL_MAXIMUM)  # the same band around the local maximum
ARRIVAL_FRACTION = 0.5  # an evaluation "is at 480" when at least this fraction of its states is near 480


def in_band(states: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    """Which ``states`` lie in ``band`` (lower edge included, upper excluded, as a histogram bin)."""
    return (states >= band[0]) & (states < band[1])


def fraction_near_maximum(states: np.ndarray, band: tuple[float, float] = NEAR_BAND) -> float:
    """The fraction of ``states`` in ``band``."""
    return float(np.mean(in_band(states, band)))


def executed_actions(states: np.ndarray) -> np.ndarray:
    """The actions an episode executed, from its T + 1 states: MultiNormEnv moves s' = float32(s + clip(a, -6, 6))
    and evaluation adds no noise, so each action is the change of the state, to within a float32 rounding of s
    (and of the [-1, 1] map for scaled runs: below 1e-4 on [0, 600]). Runs from before actions were saved get
    theirs this way."""
    return np.diff(states.reshape(-1))


def saved_actions(arrays: dict[str, np.ndarray]) -> bool:
    """Whether an eval_states.npz's arrays (read_eval_arrays) hold the actions themselves (runs since
    --save-eval-states keeps them)."""
    return any(key.endswith("_actions") for key in arrays)


def load_results(results: Path) -> dict[tuple[str, str], list[dict]]:
    """{(agent, scheme): [per-seed dict]} of the finished runs of ``results`` ({} for none), seeds ascending.
    Each dict: seed, steps, returns, states ({step: states}), near ({step: fraction near 480}), values ({step:
    normalised value curve}), value_grid, value_peak ({step: s of the curve's maximum}), state_actions ({step:
    (states, the actions chosen there)}: saved, or recovered from the states by executed_actions), actions_saved
    (whether the run saved its actions),
    wall_s (None where the run was finished by a resumed invocation), stopped (the step of a stop on a non-finite
    loss, or None) and origin (where each invocation that trained it came from, shared.provenance.origin);
    shared/authors_runs.py builds the same dicts from the authors' runs."""
    runs = defaultdict(list)
    for folder, agent, scheme, seed in finished_runs(results):
        steps, returns = read_eval_csv(folder / EVAL_CSV)
        arrays = read_eval_arrays(folder / "eval_states.npz")
        states = read_eval_states(arrays)
        grid, values = read_value_curves(folder, int(steps[-1]))
        done = read_done(folder)
        runs[(agent, scheme)].append(
            {"seed": seed, "steps": steps, "returns": returns, "states": states,
             "near": {step: fraction_near_maximum(x) for step, x in states.items()}, "values": values,
             "value_grid": grid, "value_peak": {step: float(grid[np.argmax(v)]) for step, v in values.items()},
             "state_actions": read_state_actions(arrays, executed_actions),
             "actions_saved": saved_actions(arrays),
             "wall_s": None if done.get("resumed") else done.get("wall_s"),
             "stopped": done["stopped"]["step"] if done.get("stopped") else None,
             "origin": origin(done)})
    return {key: sorted(seeds, key=lambda r: r["seed"]) for key, seeds in runs.items()}


def arrival_step(near_by_step: dict[int, float], threshold: float = ARRIVAL_FRACTION) -> int | None:
    """The first evaluation step at which at least ``threshold`` of all the evaluation's states lie near
    s = 480 (``near_by_step``: {step: that fraction}), or None if no evaluation gets there.

    Pooling the states of all episodes of one evaluation (starts drawn from U(0, 600)) makes this
    "the policy goes to 480 from most of the state space", not "one lucky episode passed by"."""
    for step in sorted(near_by_step):
        if near_by_step[step] >= threshold:
            return step
    return None


def complete(seeds) -> list[dict]:
    """The runs that reached their budget: one that stopped on a non-finite loss has no evaluation after it."""
    return [r for r in seeds if r.get("stopped") is None]


def at_maximum_at_the_end(run) -> bool:
    """Whether a run's last evaluation still meets the arrival criterion (False for a run that stopped)."""
    return run.get("stopped") is None and run["near"][max(run["near"])] >= ARRIVAL_FRACTION


def arrivals_by(seeds, limit: int | None = None) -> list[int]:
    """The arrival steps of the runs that arrive (by ``limit``, when given); a run that stopped on a non-finite
    loss counts as not arrived."""
    steps = (arrival_step(r["near"]) for r in complete(seeds))
    return [a for a in steps if a is not None and (limit is None or a <= limit)]


def common_steps(seeds) -> list[int]:
    """The evaluation steps every given run has (runs of one grid share them; a mixed folder may not)."""
    return sorted(set.intersection(*[set(r["steps"].tolist()) for r in seeds]))


def budget(runs) -> int:
    """The last evaluation step every run of the folder that was not stopped has: the budget the comparisons use."""
    return common_steps(complete([r for group in runs.values() for r in group]))[-1]


def present(runs) -> list[tuple[str, str]]:
    """(scheme, agent) pairs with at least one finished run, in the paper's order."""
    return [(scheme, agent) for scheme in SCHEMES for agent in AGENTS if (agent, scheme) in runs]


def value_at(run, step: int, key: str) -> float:
    """A run's return ('returns') or near-480 fraction ('near') at one evaluation step."""
    if key == "near":
        return run["near"][step]
    return float(run["returns"][run["steps"].tolist().index(step)])
