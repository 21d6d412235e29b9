"""The behaviour policies of one env's datasets: a plain TD3 run of td3_alh.py trained chunk by chunk in a work
folder, the medium policy (the first check that reaches a fraction of D4RL's expert return) and the expert one
(the same run continued), each kept with the replay buffer up to it; a repeated command resumes where it stopped."""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from cleanrl_alh.plumbing.eval_csv import EVAL_CSV, read_eval_csv
from cleanrl_alh.plumbing.files import save_atomically
from experiments.offline.d4rl import REF_RETURNS
from experiments.shared.runner import ROOT, call_script

EVAL_EPISODES = 10
STATE = "state.json"


@dataclass
class Training:
    """One env's behaviour run: a plain TD3 run of td3_alh.py in ``folder``, trained chunk by chunk."""

    env_id: str
    folder: Path
    seed: int
    chunk: int
    learning_starts: int
    medium_fraction: float
    max_medium_steps: int
    expert_steps: int
    torch_threads: int

    @property
    def identity(self) -> dict:
        """The settings that the finished chunks and the chosen medium policy depend on."""
        return {"env_id": self.env_id, "seed": self.seed, "chunk": self.chunk, "learning_starts": self.learning_starts,
                "medium_fraction": self.medium_fraction, "max_medium_steps": self.max_medium_steps}

    @property
    def target_return(self) -> float:
        return self.medium_fraction * REF_RETURNS[self.env_id][1]


def load_state(training: Training) -> dict:
    """The run's progress (steps trained, chosen policies) from its json, or a fresh one; refuses a
    folder made with other settings, whose chunks would not be this command's."""
    path = training.folder / STATE
    if not path.is_file():
        return {"config": training.identity, "trained_steps": 0, "medium": None, "expert": None}
    state = json.loads(path.read_text())
    if state["config"] != training.identity:
        raise RuntimeError(f"the work folder {training.folder} was made with other settings ({state['config']}); "
                           "pass another --work-dir or delete that folder")
    return state


def save_state(training: Training, state: dict) -> None:
    save_atomically(json.dumps(state, indent=1, sort_keys=True).encode(), str(training.folder / STATE))


def run_folder(training: Training) -> Path | None:
    """The td3_alh.py run folder under the work folder's runs/, if one was started."""
    runs = sorted(p for p in (training.folder / "runs").glob("*") if p.is_dir())
    if len(runs) > 1:
        raise RuntimeError(f"expected one run folder in {training.folder / 'runs'}, found {len(runs)}")
    return runs[0] if runs else None


def last_evaluation(run: Path) -> tuple[int, float]:
    """(step, mean return) of the last evaluation in a run's eval.csv."""
    steps, returns = read_eval_csv(run / EVAL_CSV)
    return int(steps[-1]), float(returns[-1])


def train_chunk(training: Training, total_steps: int) -> float:
    """Train the run up to ``total_steps`` (one more chunk) and return its evaluation there.

    The first chunk starts the run; later ones resume its checkpoint (written every chunk). A chunk
    that was interrupted resumes from the last checkpoint; one whose json update was lost re-runs
    as a no-op (the checkpoint is already at ``total_steps``) that saves the model again."""
    run = run_folder(training)
    checkpoint = run / "checkpoint.pt" if run is not None else None
    argv = [str(ROOT / "cleanrl_alh" / "td3_alh.py"), "--env-id", training.env_id, "--no-hypothesis",
            "--seed", str(training.seed), "--total-timesteps", str(total_steps),
            "--learning-starts", str(training.learning_starts), "--checkpoint-frequency", str(training.chunk),
            "--eval-frequency", str(training.chunk), "--eval-episodes", str(EVAL_EPISODES), "--save-model",
            "--torch-threads", str(training.torch_threads), "--no-progress",
            "--runs-dir", str(training.folder / "runs")]
    if checkpoint is not None and checkpoint.is_file():
        argv += ["--resume", str(checkpoint)]
    elif run is not None:
        shutil.rmtree(run)  # interrupted before its first checkpoint: nothing to keep
    training.folder.mkdir(parents=True, exist_ok=True)
    code = call_script(argv, training.folder / "log.txt")
    if code != 0:
        raise RuntimeError(f"td3_alh.py failed (exit {code}) training {training.env_id} to {total_steps} steps; "
                           f"see {training.folder / 'log.txt'}")
    step, mean = last_evaluation(run_folder(training))
    if step != total_steps:
        raise RuntimeError(f"the last evaluation of {run_folder(training)} is at step {step}, not {total_steps}")
    return mean


def train_until(training: Training, state: dict, steps: int, purpose: str,
                stop: Callable[[float], bool] = lambda r: False) -> float:
    """Train chunk after chunk until ``steps`` or until ``stop(evaluation return)``, saving progress
    after each chunk (except the stopping one: the caller saves it with what it chose); returns the
    last evaluation return."""
    run = run_folder(training)
    if state["trained_steps"] and (run is None or not (run / "checkpoint.pt").is_file()):
        raise RuntimeError(f"{training.folder / STATE} records {state['trained_steps']} trained steps but the run's "
                           "checkpoint is gone; delete that folder to start again")
    eval_return = last_evaluation(run)[1] if state["trained_steps"] else math.nan
    while state["trained_steps"] < steps:
        target = state["trained_steps"] + training.chunk
        eval_return = train_chunk(training, target)
        state["trained_steps"] = target
        print(f"{training.env_id}: trained {target} of at most {steps} steps, evaluation return "
              f"{eval_return:.1f} ({purpose})", flush=True)
        if stop(eval_return):
            break
        save_state(training, state)
    return eval_return


def ensure_medium(training: Training) -> dict:
    """Choose (once) the medium policy and keep its model and the replay buffer up to it.

    Returns the json record: step, eval_return, target_return, reached, exploration_noise. The
    model and the buffer are copied out of the run before it trains on, since the run overwrites
    its model and checkpoint at every chunk."""
    state = load_state(training)
    if state["medium"] is not None:
        return state["medium"]
    eval_return = train_until(training, state, training.max_medium_steps,
                              f"medium target {training.target_return:.1f}", lambda r: r >= training.target_return)
    step, reached = state["trained_steps"], eval_return >= training.target_return
    if not reached:
        print(f"{training.env_id}: the medium target {training.target_return:.1f} was never reached by "
              f"{step} steps; the medium policy is the one at {step} steps", flush=True)
    run = run_folder(training)
    (model,) = run.glob("*.cleanrl_model")
    saved = torch.load(model, map_location="cpu", weights_only=True)
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False)  # our own file
    buffer = ckpt["replay_buffer"]
    if ckpt["step"] != step or buffer["size"] != step:
        raise RuntimeError(f"the checkpoint of {run} is at step {ckpt['step']} with {buffer['size']} rows, "
                           f"not {step}")
    save_atomically(model.read_bytes(), str(training.folder / "medium.cleanrl_model"))
    save_atomically({"size": buffer["size"], "data": buffer["data"]}, str(training.folder / "medium_replay.pt"))
    state["medium"] = {"step": step, "eval_return": eval_return, "target_return": training.target_return,
                       "reached": bool(reached), "exploration_noise": saved["args"]["exploration_noise"]}
    save_state(training, state)
    print(f"{training.env_id}: medium policy at {step} steps, evaluation return {eval_return:.1f}", flush=True)
    return state["medium"]


def ensure_expert(training: Training) -> dict:
    """Continue the run past the medium policy to --expert-steps and keep that model.

    Returns the json record: step and eval_return."""
    ensure_medium(training)
    state = load_state(training)
    if state["expert"] is not None and state["expert"]["step"] == training.expert_steps:
        return state["expert"]
    if state["trained_steps"] > training.expert_steps:
        raise RuntimeError(f"the run in {training.folder} is already at {state['trained_steps']} steps, past "
                           f"--expert-steps {training.expert_steps}; pass another --work-dir")
    eval_return = train_until(training, state, training.expert_steps, "towards the expert policy")
    (model,) = run_folder(training).glob("*.cleanrl_model")
    save_atomically(model.read_bytes(), str(training.folder / "expert.cleanrl_model"))
    state["expert"] = {"step": training.expert_steps, "eval_return": eval_return}
    save_state(training, state)
    print(f"{training.env_id}: expert policy at {training.expert_steps} steps, evaluation return "
          f"{eval_return:.1f}", flush=True)
    return state["expert"]
