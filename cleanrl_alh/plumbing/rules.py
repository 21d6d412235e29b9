"""The rules the scripts' flags share: what each numeric flag must be, and which flags are run control, ALH-only
switches, or read by --evaluate-model. A script adds its own rules to these (a test walks each script's)."""

from __future__ import annotations

import math


def flag(name: str) -> str:
    """The command-line spelling of an Args field: ``learning_rate`` -> ``--learning-rate``."""
    return "--" + name.replace("_", "-")


def positive(x) -> bool:
    return math.isfinite(x) and x > 0  # also False for NaN and inf


def non_negative(x) -> bool:
    return math.isfinite(x) and x >= 0


# np.random.seed takes integers in [0, 2**32 - 1] only
NUMPY_SEED = (lambda x: 0 <= x < 2**32, f"in [0, {2**32 - 1}] (numpy's seed range)")


# The rules of the numeric flags that every script with hypotheses has (a test walks each script's rules).
HYPOTHESIS_RULES = {
    "hypothesis_dim": (positive, "positive"),
    "hypothesis_hidden_dim": (positive, "positive"),
    "hypothesis_learning_rate": (positive, "positive"),
    "h0_learning_rate": (positive, "positive"),
    "delta_mem": (positive, "positive"),
    "mini_batch_size": (positive, "positive"),
    "sigma": (non_negative, "a finite non-negative number"),
    "hypothesis_noise_scale": (non_negative, "a finite non-negative number"),
}
RUN_RULES = {
    "eval_frequency": (positive, "positive"),
    "eval_episodes": (positive, "positive"),
    "log_frequency": (positive, "positive"),
    "checkpoint_frequency": (non_negative, "non-negative (0: no checkpoints)"),
    "torch_threads": (non_negative, "non-negative (0: torch's default)"),
}
# Every learner's (online and offline); each script adds its own (learning rates, noise, delays).
LEARNER_RULES = {
    "seed": NUMPY_SEED,
    "total_timesteps": (positive, "positive"),
    "gamma": (lambda x: 0 <= x <= 1, "in [0, 1]"),
    "tau": (lambda x: 0 < x <= 1, "in (0, 1]"),
    "batch_size": (positive, "positive"),
    "hidden_dim": (positive, "positive"),
    **HYPOTHESIS_RULES,
    **RUN_RULES,
}
# The online scripts' shared ones: a replay buffer that fills from the environment.
ONLINE_RULES = {
    **LEARNER_RULES,
    "buffer_size": (positive, "positive"),
    "learning_starts": (non_negative, "non-negative"),
}
# Flags that may differ between a checkpoint and the run that resumes it: run control, and outputs that change
# no number of the run (evaluation draws no random numbers; value curves only read the critics).
RUN_CONTROL_FIELDS = {"total_timesteps", "resume", "checkpoint_frequency", "track", "wandb_project_name",
                      "wandb_entity", "progress", "evaluate_model", "torch_threads", "cuda", "runs_dir",
                      "exp_name", "save_model", "save_eval_states", "save_value_curves", "eval_episodes",
                      "log_frequency"}
# The online scripts' ALH-only switches, refused beside --no-hypothesis (the sizes and rates of the hypothesis
# model are not: a grid may pass one set of them to every agent, and a plain agent builds no model to use them).
ALH_SWITCHES = ["adaptive", "detach", "localization", "adaptation", "authors_rollout", "hypothesis_input_scale"]
# The flags --evaluate-model reads; the model file holds all the others.
EVAL_FIELDS = {"evaluate_model", "eval_episodes", "adaptation", "seed", "cuda", "torch_threads", "progress"}


