"""What an online run's evaluations leave beside eval.csv, carried from one checkpoint to the next: the states of
their episodes (--save-eval-states: eval_states.npz), MultiNormEnv's value curves of the critics
(--save-value-curves: value_curves.npz) and the h' the last evaluation ended with."""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
import torch

from cleanrl_alh.plumbing.files import write_npz


def write_eval_states(path: str, eval_states: dict[int, list[dict]]) -> None:
    """eval_states.npz, atomically, from {evaluation step: one record per episode}: ``step{k}_episode{i}`` holds
    the episode's raw states (T + 1, |s|), ``..._actions`` its executed actions (T, |a|) and, for an agent with
    hypotheses, ``..._h_norms`` the norm of the h' each action was chosen with (T,): a record's "states",
    "actions" and "h_norms" (evaluation.evaluation_episodes)."""
    arrays = {}
    for step, episodes in eval_states.items():
        for i, record in enumerate(episodes):
            key = f"step{step}_episode{i}"
            arrays[key] = record["states"]
            arrays.update({f"{key}_{name}": record[name] for name in ("actions", "h_norms") if name in record})
    write_npz(path, arrays)


def multinorm_value_curve(q: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(raw, normalised) values of ``q`` over MultiNormEnv's VALUE_GRID (``envs.value_curve``: the paper's
    value monitoring). The project's ``envs`` package is imported here, where a run needs it."""
    from envs import VALUE_GRID, value_curve

    return value_curve(q, VALUE_GRID)


def write_value_curves(path: str, curves: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
    """value_curves.npz, atomically: ``grid`` (G,), MultiNormEnv's VALUE_GRID, ``steps`` (E,), ``raw`` and
    ``normalised`` (E, G) from ``curves`` = {evaluation step: ``multinorm_value_curve`` of that step}."""
    from envs import VALUE_GRID

    steps = sorted(curves)
    write_npz(path, {"grid": np.asarray(VALUE_GRID), "steps": np.array(steps, dtype=np.int64),
                     "raw": np.stack([curves[k][0] for k in steps]),
                     "normalised": np.stack([curves[k][1] for k in steps])})


class EvalOutputs:
    """The evaluations' outputs beside eval.csv, in the folder of ``run`` (a ``run.Run``, whose --save-eval-states and
    --save-value-curves they follow): ``record`` after each evaluation, ``state_dict`` into every checkpoint, and the
    run's checkpoint (if it resumes one) to go on from. ``last_h`` is the h' the last evaluation ended with (a
    tensor, or None): --authors-rollout's ALH-g acts on it, and the value curves and the model file read it."""

    def __init__(self, run):
        self.run_dir, self.save_eval_states = run.dir, run.args.save_eval_states
        self.save_value_curves = run.args.save_value_curves
        saved = run.checkpoint or {}
        self.eval_states, self.value_curves = saved.get("eval_states", {}), saved.get("value_curves", {})
        self.last_h = saved.get("last_eval_h")

    def record(self, step: int, episodes: list | None = None, last_h=None, value_of: Callable | None = None) -> None:
        """The evaluation after ``step`` steps: its ``episodes`` into eval_states.npz (--save-eval-states), and the
        critics' value curve, ``value_of(h')`` being their q(s, a) given the h' the evaluation left (``last_h``),
        into value_curves.npz (--save-value-curves)."""
        if last_h is not None:  # a tensor: the model file holds tensors only (weights_only=True loads it)
            self.last_h = torch.as_tensor(last_h)
        if self.save_eval_states:
            self.eval_states[step] = episodes
            write_eval_states(os.path.join(self.run_dir, "eval_states.npz"), self.eval_states)
        if self.save_value_curves:  # reads the critics only: no random numbers, nothing else changes
            self.value_curves[step] = multinorm_value_curve(value_of(self.last_h))
            write_value_curves(os.path.join(self.run_dir, "value_curves.npz"), self.value_curves)

    def state_dict(self) -> dict:
        return {"eval_states": self.eval_states, "value_curves": self.value_curves, "last_eval_h": self.last_h}
