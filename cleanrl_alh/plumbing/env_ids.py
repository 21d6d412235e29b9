"""Environment ids as ``gym.make`` reads them (``my_pkg:MyEnv-v0`` included), the spaces an agent needs, and
--bias-scheme read from MultiNormEnv's own module (``envs.multinorm.BIAS_SCHEME``), which only that flag imports."""

from __future__ import annotations

import importlib
import sys

import gymnasium as gym

from cleanrl_alh.plumbing.errors import ConfigError

MULTINORM_ID, MULTINORM_ENTRY_POINT = "MultiNormEnv-v0", "envs.multinorm:MultiNormEnv"


def env_spec(env_id: str) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, found as ``gym.make`` finds it: ``my_pkg:MyEnv-v0`` imports
    ``my_pkg`` (which registers ``MyEnv-v0``) first. The project's ``MultiNormEnv-v0`` is registered by
    importing its ``envs`` package here, on first use only, so that a copied script runs beside a
    research repository's own ``envs`` package on any other environment."""
    module, _, name = env_id.rpartition(":")
    try:
        if module:
            importlib.import_module(module)
        elif name == MULTINORM_ID and name not in gym.registry:
            importlib.import_module("envs")
    except Exception as e:
        what = f"module {module!r} of --env-id {env_id!r}" if module else "the project's envs package"
        raise ConfigError(f"cannot import {what} ({type(e).__name__}: {e}); check that it is importable from "
                          "here (installed, or on PYTHONPATH).") from None
    if name == MULTINORM_ID and not module and name not in gym.registry:
        shadow = getattr(sys.modules.get("envs"), "__file__", None)
        raise ConfigError(f"{MULTINORM_ID} is registered by this project's envs package, but the envs package "
                          f"found here is another one ({shadow}); run from a folder where Python finds "
                          "cleanrl-alh's envs, or pick another environment.")
    if name not in gym.registry:
        hint = f" (importing {module!r} did not register it)" if module else ""
        raise ConfigError(f"unknown environment id {name!r}{hint}: pick a registered id such as 'Hopper-v4' or "
                          "'MultiNormEnv-v0', or 'my_module:MyEnv-v0' for an env that my_module registers.")
    return gym.spec(name)


def is_multinorm(env_id: str) -> bool:
    """Whether ``env_id`` (registered: see ``env_spec``) is the paper's case-study environment."""
    return env_spec(env_id).entry_point == MULTINORM_ENTRY_POINT


def check_env_spaces(env_id: str, learner: str, bias_scheme: bool = False) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """The observation and action spaces of ``env_id`` (with --bias-scheme's kwargs), made once to look: a
    one-sentence ConfigError for an env that cannot be made, an action space that is not a Box (``learner``, e.g.
    "TD3", names who needs one), or an observation space that is not a flat Box."""
    env_spec(env_id)  # registers what gym.make needs (MultiNormEnv-v0, a module:id's module)
    try:
        probe = gym.make(env_id, **bias_scheme_kwargs(bias_scheme))
    except Exception as e:
        raise ConfigError(f"cannot make environment {env_id!r}: {e}") from None
    obs_space, act_space = probe.observation_space, probe.action_space
    probe.close()
    if not isinstance(act_space, gym.spaces.Box):
        raise ConfigError(f"{env_id} has a {type(act_space).__name__} action space; {learner} needs a continuous "
                          "(Box) action space.")
    if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1):
        raise ConfigError(f"{env_id} has observation space {obs_space}; this script needs a flat Box.")
    return obs_space, act_space


def bias_scheme_kwargs(bias_scheme: bool) -> dict:
    """gym.make's kwargs of training episodes: under --bias-scheme, MultiNormEnv's (``envs.multinorm.BIAS_SCHEME``)."""
    if not bias_scheme:
        return {}
    from envs.multinorm import BIAS_SCHEME

    return dict(BIAS_SCHEME["make"])


def bias_scheme_eval_options(bias_scheme: bool) -> dict | None:
    """reset's options of evaluation episodes: under --bias-scheme, MultiNormEnv's (they still start anywhere)."""
    if not bias_scheme:
        return None
    from envs.multinorm import BIAS_SCHEME

    return dict(BIAS_SCHEME["evaluation_reset"])
