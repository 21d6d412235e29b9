"""Checkpoints and model files: loading them safely and with one-sentence errors, the flags and weights they hold,
every random generator's state, the vector env's snapshot (MuJoCo's physics included), the hypothesis model's
entries, and putting an online run's training state back (``resume_training``)."""

from __future__ import annotations

import copy
import dataclasses
import os
import pickle
import random
from collections.abc import Iterable

import cloudpickle
import gymnasium as gym
import numpy as np
import torch

from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.obs_maps import Inputs, MappedObservation, ObsNormalization
from cleanrl_alh.plumbing.replay_buffer import ReplayBuffer


def load_checkpoint(path: str, script: str | None, required: Iterable[str] = ("args", "actor"),
                    trusted: bool = False) -> dict:
    """Load a file written by ``script`` (e.g. "td3_alh"; None: by any agent script): a saved model, or with
    ``trusted`` a training checkpoint.

    A saved model (``--save-model``) holds tensors and plain containers only, and is loaded with
    ``weights_only=True``: a model file from elsewhere cannot run code. A training checkpoint also
    holds pickled envs and RNG states, which only a full unpickling restores; ``trusted=True``
    (``--resume``) allows that, so resume your own checkpoints only."""
    if not os.path.isfile(path):
        raise ConfigError(f"checkpoint {path!r} does not exist.")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=not trusted)
    except pickle.UnpicklingError as e:
        if trusted or "Unsupported global" not in str(e):
            raise ConfigError(f"cannot read checkpoint {path!r}: the file is corrupt or not a checkpoint; "
                              "use another one or start a fresh run.") from None
        raise ConfigError(f"{path!r} holds pickled objects (a training checkpoint, or a file from elsewhere) and "
                          "is not loaded here for safety: pass a model file written by --save-model, or resume "
                          "your own checkpoint with --resume.") from None
    except Exception as e:
        raise ConfigError(f"cannot read checkpoint {path!r} ({type(e).__name__}): the file is corrupt or "
                          "not a checkpoint; use another one or start a fresh run.") from None
    if not isinstance(ckpt, dict) or "script" not in ckpt or script not in (None, ckpt["script"]) \
            or any(k not in ckpt for k in required):
        what = f"a {script}.py checkpoint" if script else "an agent script's checkpoint"
        raise ConfigError(f"{path!r} is not {what} (missing entries); was it written by another script?")
    return ckpt


def saved_args(args_class, ckpt: dict, **overrides):
    """The ``args_class`` a checkpoint or model file was written with, ``overrides`` replacing some fields.
    A field the file lacks (a flag newer than the file) takes its default; one this version lacks is dropped."""
    names = {field.name for field in dataclasses.fields(args_class)}
    return args_class(**{**{k: v for k, v in ckpt["args"].items() if k in names}, **overrides})


def load_weights(path: str, script: str, ckpt: dict, modules: dict) -> None:
    """``module.load_state_dict(ckpt[key])`` for each key and module (or optimizer; None: skipped) of a file
    written by ``script``. The modules are built from the file's own flags, so one whose tensors do not fit comes
    from another version of the script: one sentence, not a traceback."""
    for key, module in modules.items():
        if module is None:
            continue
        try:
            module.load_state_dict(ckpt[key])
        except (RuntimeError, KeyError, ValueError, TypeError, AttributeError) as e:
            raise ConfigError(f"{path!r} does not fit the networks of this {script}.py ({key}: {type(e).__name__}); "
                              "it was written by another version of the script: use that version.") from None


def rng_state(device: torch.device) -> dict:
    """Every random generator a run draws from, for a checkpoint."""
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state() if device.type == "cuda" else None}


def set_rng_state(state: dict, device: torch.device) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and state["cuda"] is not None:
        torch.cuda.set_rng_state(state["cuda"])


def hypothesis_checkpoint(model: HypothesisModel | None) -> dict:
    """A checkpoint's entries for the hypothesis source: its parameters and its optimisers' states (a stand-in's
    fixed h has none)."""
    if model is None:
        return {}
    return {"hypothesis_model": model.state_dict(), "hypothesis_optimizers": model.optimizer_state_dict()}


def load_hypothesis_checkpoint(model: HypothesisModel | None, saved: dict) -> None:
    """Inverse of ``hypothesis_checkpoint``, on ``model`` (None: nothing to load)."""
    if model is not None:
        model.load_state_dict(saved["hypothesis_model"])
        model.load_optimizer_state_dict(saved["hypothesis_optimizers"])


def online_checkpoint(obs, envs, replay_buffer: ReplayBuffer, model, outputs) -> dict:
    """What every online script's checkpoint holds beside its networks and optimisers: the current observations, the
    vector env's snapshot, the replay buffer, the hypothesis source's entries and the evaluations' outputs (an
    EvalOutputs); ``resume_training`` puts them back."""
    state = {**outputs.state_dict(), **hypothesis_checkpoint(model), "obs": obs, "envs": snapshot_envs(envs)}
    return {**state, "replay_buffer": replay_buffer.state_dict()}


def snapshot_envs(vector_env) -> dict:
    """Everything needed to continue the vector env exactly: the pickled wrappers and sub-envs, plus
    each MuJoCo sub-env's full integration state and RNG (pickling a MuJoCo env rebuilds it fresh)."""
    import mujoco

    shallow = copy.copy(vector_env)
    shallow.env_fns = None  # closures over the hypothesis model: not needed after construction
    physics = []
    for env in vector_env.envs:
        sim = env.unwrapped
        if isinstance(getattr(sim, "data", None), mujoco.MjData):
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            state = np.empty(mujoco.mj_stateSize(sim.model, spec))
            mujoco.mj_getState(sim.model, sim.data, state, spec)
            physics.append((state, sim.np_random.bit_generator.state))
        else:
            physics.append(None)
    return {"pickled": cloudpickle.dumps(shallow), "mujoco": physics}


def restore_envs(snapshot: dict, model=None, inputs: Inputs | None = None):
    """The vector env of ``snapshot_envs``; ``model`` goes back into every hypothesis wrapper (a pickled
    HypothesisObservationWrapper drops its model: its ``set_model``), and with --normalize-obs the run's own
    ObsNormalization and hypothesis input map (``inputs``) into the wrappers that hold pickled copies of them
    (``MappedObservation.set_map``, ``set_model``), so that statistics fitted after the snapshot reach the envs."""
    import mujoco

    vector_env = cloudpickle.loads(snapshot["pickled"])
    normalized = inputs is not None and isinstance(inputs.obs, ObsNormalization)
    for env, saved in zip(vector_env.envs, snapshot["mujoco"], strict=True):
        if saved is not None:
            sim = env.unwrapped
            mujoco.mj_setState(sim.model, sim.data, saved[0], mujoco.mjtState.mjSTATE_INTEGRATION)
            sim.np_random.bit_generator.state = saved[1]
        while isinstance(env, gym.Wrapper):
            if isinstance(env, HypothesisObservationWrapper) and model is not None and normalized:
                env.set_model(model, inputs.hypothesis)
            elif isinstance(env, HypothesisObservationWrapper) and model is not None:
                env.set_model(model)
            if isinstance(env, MappedObservation) and normalized:
                env.set_map(inputs.obs)
            env = env.env
    return vector_env


def resume_training(saved: dict, envs, replay_buffer: ReplayBuffer, model, device, inputs: Inputs | None = None):
    """Put an online checkpoint's replay buffer, hypothesis source (a hypothesis model with its optimisers), the
    --normalize-obs statistics (into ``inputs.obs``), envs and random generators back; returns (envs, obs) to go on
    with. The networks and their optimisers are the script's to load."""
    replay_buffer.load_state_dict(saved["replay_buffer"])
    load_hypothesis_checkpoint(model, saved)
    if inputs is not None and isinstance(inputs.obs, ObsNormalization):
        inputs.obs.load_state_dict(saved["obs_normalization"])
    envs.close()
    envs = restore_envs(saved["envs"], model, inputs)
    set_rng_state(saved["rng"], device)
    return envs, saved["obs"]
