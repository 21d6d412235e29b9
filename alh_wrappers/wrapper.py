"""HypothesisObservationWrapper: append the (adaptive) hypothesis h'_0 to every observation."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from alh_wrappers.model import HypothesisModel

KEEP = object()  # set_model's default: the wrapper keeps its hypothesis_input


def split_observation(obs: Any, state_dim: int) -> tuple[Any, Any]:
    """(s, h') of observations [s, h']: one (|s| + d_H,) or a batch (..., |s| + d_H), numpy or torch, whose first
    ``state_dim`` = |s| columns are the state; both are views of ``obs`` (h' is empty for an observation without
    one). The one split of [s, h'] in the project: the wrapper's ``split`` and the agent scripts use it.

    Example:
        >>> s, h = split_observation(np.arange(5.0), 2)
        >>> s.tolist(), h.tolist()
        ([0.0, 1.0], [2.0, 3.0, 4.0])
    """
    return obs[..., :state_dim], obs[..., state_dim:]


class HypothesisObservationWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Observations become [s, h'] with h' the current hypothesis (Algorithm 1).

    * On reset, h' is the model's *live* h_0 (read at that moment, so it follows training).
      ``reset_hypothesis=False`` does that on the first reset only and then carries h' over from
      one episode to the next, as the authors' evaluation did (a quirk, not Algorithm 1). A seeded
      reset then no longer fixes the observations, so gymnasium's check_env fails its determinism check.
    * ``adaptive=True``: after each step, h' = normalize(h' + M({(s, a, r)})) with the previous
      observation s, the executed action a and the reward r. ``adaptive=False``: h' stays
      the live h_0 (ALH-g data collection and the ``no-adaptation`` ablation).
    * The observation space is ``Box(float32)`` of size |s| + d_H: the wrapped env's observation s
      (``state_dim`` = |s| entries, kept as ``state``), then h'. ``split(obs)`` gives (s, h') of
      one observation or a batch.
    * ``hypothesis_input``: a map applied to s before it enters M's tuple, for an agent whose M reads
      other states than the wrapped env gives (e.g. raw states under a scaling wrapper); default: s as
      it is. It must be picklable for checkpoints of the env (a plain function or object, no lambda).

    ``adaptive`` defaults to True, ALH's inference-time behaviour (Algorithm 1's adaptive rollout,
    which every evaluation of the agent scripts uses); the scripts' default agent, ALH-g, collects
    its training data with ``adaptive=False`` and ``--adaptive`` (ALH-a) with True (docs/plugin.md).

    The wrapper shares ``model`` with the agent, so it must run in the process that made the model:
    use it directly or inside ``gym.vector.SyncVectorEnv`` (each sub-env keeps and resets its own
    h'), never inside ``AsyncVectorEnv``, whose workers would each hold a copy that training never
    updates: reset and step refuse a model made in another process, and AsyncVectorEnv raises
    that error in the main process. A pickled wrapper drops the model; give it back with
    ``set_model`` after unpickling.

    Example:
        >>> import gymnasium as gym, envs
        >>> from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
        >>> env = gym.make("MultiNormEnv-v0")
        >>> model = HypothesisModel.for_env(env, hidden_dim=64)
        >>> env = HypothesisObservationWrapper(env, model, adaptive=True)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape  # 1 state entry + 64 hypothesis entries
        (65,)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> round(float(np.linalg.norm(obs[1:])), 4)  # h' after one adaptive step is a unit vector
        1.0
    """

    def __init__(self, env: gym.Env, model: HypothesisModel, adaptive: bool = True, reset_hypothesis: bool = True,
                 hypothesis_input: Callable[[np.ndarray], np.ndarray] | None = None):
        if isinstance(env, gym.vector.VectorEnv):
            raise TypeError(
                "HypothesisObservationWrapper wraps a single env: wrap each sub-env inside "
                "gym.vector.SyncVectorEnv([...]) instead of the vector env."
            )
        gym.utils.RecordConstructorArgs.__init__(self, model=model, adaptive=adaptive,
                                                 reset_hypothesis=reset_hypothesis, hypothesis_input=hypothesis_input)
        super().__init__(env)
        space = env.observation_space
        if not (isinstance(space, spaces.Box) and len(space.shape) == 1):
            raise TypeError(f"HypothesisObservationWrapper needs a flat Box observation space, got {space}.")
        if not (isinstance(env.action_space, spaces.Box) and len(env.action_space.shape) == 1):
            raise TypeError(f"HypothesisObservationWrapper needs a flat Box action space, got {env.action_space}.")
        if (model.obs_dim, model.action_dim) != (space.shape[0], env.action_space.shape[0]):
            raise ValueError(
                f"the model was built for |s| = {model.obs_dim}, |a| = {model.action_dim}, but the env "
                f"has |s| = {space.shape[0]}, |a| = {env.action_space.shape[0]}."
            )
        self.model = model
        self.adaptive = adaptive
        self.reset_hypothesis = reset_hypothesis
        self.hypothesis_input = hypothesis_input
        self.state_dim = space.shape[0]
        inf = np.full(model.hypothesis_dim, np.inf, dtype=np.float32)
        self.observation_space = spaces.Box(
            low=np.concatenate([space.low.astype(np.float32), -inf]),
            high=np.concatenate([space.high.astype(np.float32), inf]),
            dtype=np.float32,
        )
        self.hypothesis: torch.Tensor | None = None
        self.state: np.ndarray | None = None

    def split(self, obs: Any) -> tuple[Any, Any]:
        """(s, h') of observations [s, h'] of this wrapper (``split_observation``)."""
        return split_observation(obs, self.state_dim)

    def set_model(self, model: HypothesisModel, hypothesis_input: Any = KEEP) -> None:
        """Attach the live model again (after unpickling, e.g. when resuming a checkpoint), and where given the live
        ``hypothesis_input`` (a map that changes after the pickle was made; default: keep the wrapper's own)."""
        self.model = model
        if hypothesis_input is not KEEP:
            self.hypothesis_input = hypothesis_input

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        # a pickled copy of the model would silently go stale: drop it, also from the recorded kwargs
        state["model"] = None
        state["_saved_kwargs"] = {**state["_saved_kwargs"], "model": None}
        return state

    def _augment(self, state: np.ndarray) -> np.ndarray:
        self.state = state
        h = self.hypothesis.detach().cpu().numpy()
        return np.concatenate([np.asarray(state, dtype=np.float32), h.astype(np.float32)])

    def _check_model(self) -> None:
        if self.model is None:
            raise RuntimeError("this unpickled HypothesisObservationWrapper has no model: call set_model(model).")
        if getattr(self.model, "process_id", os.getpid()) != os.getpid():
            raise RuntimeError(
                "HypothesisObservationWrapper cannot run in another process than its hypothesis model's (an "
                "AsyncVectorEnv worker, say): that copy of the model would never see training; use "
                "gym.vector.SyncVectorEnv so that every sub-env shares the live model."
            )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._check_model()
        state, info = self.env.reset(seed=seed, options=options)
        if self.reset_hypothesis or self.hypothesis is None:
            self.hypothesis = self.model.h0.detach().clone()
        return self._augment(state), info

    def step(self, action):
        self._check_model()
        previous = self.state if self.hypothesis_input is None else self.hypothesis_input(self.state)
        state, reward, terminated, truncated, info = self.env.step(action)
        if self.adaptive:
            model = self.model
            device = model.h0.device
            with torch.no_grad():
                x = torch.as_tensor(
                    np.concatenate([np.asarray(previous, np.float32).reshape(-1),
                                    np.asarray(action, np.float32).reshape(-1),
                                    np.asarray([reward], np.float32)]),
                    device=device,
                )
                self.hypothesis = model.incremental(self.hypothesis, x)
        else:
            self.hypothesis = self.model.h0.detach().clone()
        return self._augment(state), reward, terminated, truncated, info
