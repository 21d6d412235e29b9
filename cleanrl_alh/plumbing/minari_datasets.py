"""Finding the offline script's Minari datasets: a local dataset by id, checked for what TD3+BC needs, with the
spec of its evaluation environment; the sentence that says how to get a missing one (this project's alh- datasets
are made by experiments.offline.make_datasets --dataset-id, any other is downloaded); and the evaluation
environment a model file keeps, so that --evaluate-model needs no dataset."""

from __future__ import annotations

import os

import gymnasium as gym
import minari
import numpy as np
from gymnasium.envs.registration import EnvSpec

from cleanrl_alh.plumbing.errors import ConfigError


def local_dataset_ids():
    return sorted(minari.list_local_datasets())


def dataset_hint(dataset_id):
    """How to get a missing dataset: this project's own (alh-...) is made again by experiments.offline.make_datasets,
    which reads the id itself (its presets, envs and kinds are its own), any other is downloaded."""
    if not dataset_id.startswith("alh-"):
        return f"get it with `minari download {dataset_id}` where there is internet"
    return (f"no server has this project's alh- datasets: make it with `python -m experiments.offline.make_datasets "
            f"--dataset-id {dataset_id}` (or again with the command that made it)")


def missing_dataset(dataset_id):
    """The sentence that says a dataset is not there and how to get it, or None where it is there."""
    local = local_dataset_ids()
    if dataset_id in local:
        return None
    where = os.environ.get("MINARI_DATASETS_PATH", "~/.minari/datasets")
    return (f"no Minari dataset {dataset_id!r} in {where} (present: {', '.join(local) or 'none'}); "
            f"{dataset_hint(dataset_id)}.")


def load_dataset(dataset_id):
    """The Minari dataset of that id under MINARI_DATASETS_PATH, checked for what TD3+BC needs, and the spec of
    its evaluation env (recover_environment's: the eval env it recorded, else the env it was collected on)."""
    if missing := missing_dataset(dataset_id):
        raise ConfigError(missing)
    try:
        dataset = minari.load_dataset(dataset_id)
    except Exception as e:
        raise ConfigError(f"cannot load the Minari dataset {dataset_id!r}: {e}") from None
    for what, space in (("action", dataset.action_space), ("observation", dataset.observation_space)):
        if not (isinstance(space, gym.spaces.Box) and len(space.shape) == 1):
            raise ConfigError(f"the dataset {dataset_id!r} has the {what} space {space}; this script needs a flat Box.")
    if not (np.isfinite(dataset.action_space.low).all() and np.isfinite(dataset.action_space.high).all()):
        raise ConfigError(f"the dataset {dataset_id!r} has an unbounded action space; the actor's tanh needs bounds.")
    if dataset.total_steps == 0:
        raise ConfigError(f"the dataset {dataset_id!r} holds no transitions.")
    try:
        env = dataset.recover_environment(eval_env=True)
    except Exception as e:
        raise ConfigError(f"cannot recover the evaluation environment of the dataset {dataset_id!r} "
                          f"({type(e).__name__}: {e}); it needs an env spec that gym.make can build.") from None
    shapes, spec = (env.observation_space.shape, env.action_space.shape), env.spec
    env.close()
    if shapes != (dataset.observation_space.shape, dataset.action_space.shape):
        raise ConfigError(f"the environment of the dataset {dataset_id!r} has observation and action shapes {shapes}, "
                          "unlike the dataset's.")
    return dataset, spec


def model_file_env(path, ckpt, obs_dim):
    """The evaluation env's spec and action space of a saved model: from the spec the file keeps, without the
    dataset."""
    if "env_spec" not in ckpt:
        raise ConfigError(f"{path!r} keeps no evaluation environment: it is not a td3_bc_alh.py model file of this "
                          "version.")
    try:
        env_spec = EnvSpec.from_json(ckpt["env_spec"])
        env = gym.make(env_spec)
    except Exception as e:
        raise ConfigError(f"cannot make the evaluation environment that {path!r} keeps ({type(e).__name__}: "
                          f"{e}); it needs an env spec that gym.make can build here.") from None
    obs_shape, action_space = env.observation_space.shape, env.action_space
    env.close()
    if obs_shape != (obs_dim,):
        raise ConfigError(f"the evaluation environment of {path!r} observes the shape {obs_shape}, its state "
                          f"statistics have {obs_dim} dimensions; it was written by another version of the script.")
    return env_spec, action_space
