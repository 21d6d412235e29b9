"""The maps between the env's raw states and the states the networks and the hypothesis model read: the scaling
of bounded dimensions onto [-1, 1] (--scale-bounded-obs), the standardisation by the warm-up's statistics
(--normalize-obs), and the hypothesis model's own input (--hypothesis-input-scale); ``Inputs`` holds a run's, with
the kwargs and reset options of --bias-scheme, and makes its envs.

Each map is x -> (x - centre) / half_range per dimension, in float32, with ``raw`` its inverse and ``wrap`` the
env wrapper that applies it, so that the replay buffer, the actor and the critics all see the mapped states.
``fit_obs_normalization`` fixes --normalize-obs's statistics when training starts.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from cleanrl_alh.plumbing.env_ids import bias_scheme_eval_options, bias_scheme_kwargs
from cleanrl_alh.plumbing.files import write_json
from cleanrl_alh.plumbing.replay_buffer import ReplayBuffer

OBS_NORMALIZATION = "obs_normalization.json"  # --normalize-obs's statistics, in the run folder


class BoundedObsScaling:
    """x -> (x - centre) / half_range on the observation dimensions whose Box has both bounds finite,
    mapping them onto [-1, 1]; the other dimensions pass unchanged ((x - 0) / 1 == x exactly), in float32.
    ``wrap(env)`` puts it around an env (``MappedObservation``); ``raw(y)`` maps back.

    Written here rather than with gymnasium's ``RescaleObservation`` (g x + b): (x - c) / h is exact at
    the bounds, where g x + b is off by a rounding for most values (and at 600 lands on 1 only by luck),
    and it gives bit for bit the inputs that sac_alh.py's networks computed when they scaled themselves.

    Example:
        >>> scaling = BoundedObsScaling(gym.spaces.Box(np.array([0.0, -np.inf]), np.array([600.0, np.inf])))
        >>> scaling(np.array([0.0, 5.0])).tolist(), scaling(np.array([450.0, -2.5])).tolist()
        ([-1.0, 5.0], [0.5, -2.5])
    """

    def __init__(self, space: gym.spaces.Box):
        low, high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.bounded = np.isfinite(low) & np.isfinite(high)
        finite_low, finite_high = np.where(self.bounded, low, -1.0), np.where(self.bounded, high, 1.0)
        self.centre = ((finite_high + finite_low) / 2).astype(np.float32)  # 0 where unbounded
        self.half_range = ((finite_high - finite_low) / 2).astype(np.float32)  # 1 where unbounded
        self.space = gym.spaces.Box(np.where(self.bounded, -1.0, low).astype(np.float32),
                                    np.where(self.bounded, 1.0, high).astype(np.float32), dtype=np.float32)

    def own(self, x: np.ndarray) -> np.ndarray:
        """This map's own step, (x - centre) / half_range, without any map it composes with."""
        return (np.asarray(x, dtype=np.float32) - self.centre) / self.half_range

    def own_inverse(self, y: np.ndarray) -> np.ndarray:
        """The inverse of ``own``."""
        return np.asarray(y, dtype=np.float32) * self.half_range + self.centre

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.own(x)

    def raw(self, y: np.ndarray) -> np.ndarray:
        """The raw observation of a scaled one (equal up to a float32 rounding: 3e-5 on [0, 600])."""
        return self.own_inverse(y)

    def wrap(self, env: gym.Env) -> gym.Env:
        return MappedObservation(env, self)


class MappedObservation(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Observations x -> ``obs_map(x)`` in ``obs_map.space`` (gymnasium's TransformObservation with a public way
    back): ``set_map`` puts the run's own map into a pickled copy (a checkpoint's envs), so that --normalize-obs
    statistics fitted after the snapshot reach it."""

    def __init__(self, env: gym.Env, obs_map: BoundedObsScaling):
        gym.utils.RecordConstructorArgs.__init__(self, obs_map=obs_map)
        gym.ObservationWrapper.__init__(self, env)
        self.set_map(obs_map)

    def set_map(self, obs_map: BoundedObsScaling) -> None:
        self.obs_map, self.observation_space = obs_map, obs_map.space

    def observation(self, observation):
        return self.obs_map(observation)


def obs_scaling(space: gym.spaces.Box, enabled: bool) -> BoundedObsScaling | None:
    """The scaling of ``--scale-bounded-obs``, or None where it is off or would change nothing (no
    dimension with both bounds finite, as on MuJoCo): then the env and every number stay exactly raw."""
    if not enabled or not (np.isfinite(space.low) & np.isfinite(space.high)).any():
        return None
    return BoundedObsScaling(space)


class ObsNormalization(BoundedObsScaling):
    """--normalize-obs: each dimension standardised, x -> (inner(x) - mean) / std, where ``inner`` is the
    --scale-bounded-obs map (or None) and mean and std (ddof 0) are those of the replay buffer's states when
    training starts, the random warm-up's (``fit``), fixed for the rest of the run; the identity before.

    Fixed rather than running statistics: the replay buffer keeps states from the whole run, and statistics that
    went on moving would change, under the critics, what every stored state means; fixed ones make the buffer one
    input space, and a resumed run, a model file and its evaluation exactly the same map. A dimension whose
    warm-up std is below MIN_STD (constant during the warm-up) is centred and not scaled: std is taken as 1.

    Example:
        >>> norm = ObsNormalization(gym.spaces.Box(-np.inf, np.inf, (2,)))
        >>> norm(np.array([3.0, 4.0])).tolist()  # not fitted yet: the identity
        [3.0, 4.0]
        >>> norm.fit(np.array([[1.0, 5.0], [3.0, 5.0]]))  # the second dimension did not vary
        [1]
        >>> norm(np.array([3.0, 4.0])).tolist(), norm.raw(np.array([1.0, -1.0])).tolist()
        ([1.0, -1.0], [3.0, 4.0])
    """

    MIN_STD = 1e-6

    def __init__(self, space: gym.spaces.Box, inner: BoundedObsScaling | None = None):
        self.inner = inner
        dim = space.shape[0]
        self.centre, self.half_range = np.zeros(dim, np.float32), np.ones(dim, np.float32)
        self.fitted = False
        self.space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)

    def fit(self, states: np.ndarray) -> list[int]:
        """Fix mean and std to those of ``states`` (N, |s|), already mapped by ``inner``; returns the dimensions
        whose std was below MIN_STD. The arrays change in place: every env and map that holds this object
        sees the new statistics."""
        states = np.asarray(states, dtype=np.float64)
        mean, std = states.mean(axis=0), states.std(axis=0)
        flat = np.flatnonzero(std < self.MIN_STD)
        std[flat] = 1.0
        self.centre[:], self.half_range[:] = mean, std
        self.fitted = True
        return flat.tolist()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.own(x if self.inner is None else self.inner(x))

    def raw(self, y: np.ndarray) -> np.ndarray:
        x = self.own_inverse(y)
        return x if self.inner is None else self.inner.raw(x)

    def standardise(self, x: torch.Tensor) -> torch.Tensor:
        """(x - mean) / std of states already mapped by ``inner``, as torch tensors (a replay buffer's columns)."""
        return (x - torch.as_tensor(self.centre, device=x.device)) / torch.as_tensor(self.half_range, device=x.device)

    def state_dict(self) -> dict:
        return {"mean": torch.from_numpy(self.centre.copy()), "std": torch.from_numpy(self.half_range.copy()),
                "fitted": self.fitted}

    def load_state_dict(self, state: dict) -> None:
        self.centre[:], self.half_range[:] = state["mean"].numpy(), state["std"].numpy()
        self.fitted = bool(state["fitted"])


def obs_map(space: gym.spaces.Box, scale_bounded_obs: bool, normalize_obs: bool,
            saved: dict | None = None) -> BoundedObsScaling | None:
    """What the buffer and the networks see instead of raw states: --normalize-obs's ObsNormalization (of the
    --scale-bounded-obs states where that is on too; with a model file's or checkpoint's ``saved`` statistics),
    else obs_scaling's map, or None for raw states."""
    scaling = obs_scaling(space, scale_bounded_obs)
    if not normalize_obs:
        return scaling
    normalization = ObsNormalization(space, scaling)
    if saved is not None:
        normalization.load_state_dict(saved)
    return normalization


def fit_obs_normalization(normalization: ObsNormalization, replay_buffer: ReplayBuffer, obs: np.ndarray,
                          run_dir: str, say: Callable[[str], None] = print) -> np.ndarray:
    """--normalize-obs when training starts: fix the statistics to those of the buffer's states (the warm-up's),
    standardise the states already stored (obs and next_obs) in place, record the statistics in
    ``run_dir``/OBS_NORMALIZATION and ``say`` so (and which dimensions did not vary); returns the current
    observations standardised (their first |s| columns: an ALH observation's h' stays as it is)."""
    flat = normalization.fit(replay_buffer.stored("obs").cpu().numpy())
    replay_buffer.map_states(normalization.standardise)
    obs = obs.copy()
    dim = len(normalization.centre)
    obs[:, :dim] = normalization.own(obs[:, :dim])  # the env already applied the inner map
    path = os.path.join(run_dir, OBS_NORMALIZATION)
    write_json(path, {"step": replay_buffer.size, "mean": normalization.centre.tolist(),
                      "std": normalization.half_range.tolist(), "constant_dims": flat}, indent=1)
    line = f"--normalize-obs: the mean and std of {replay_buffer.size} warm-up states are fixed ({path})"
    if flat:
        line += f"; dimensions {flat} did not vary (std < {normalization.MIN_STD}): centred, not scaled"
    say(line)
    return obs


class HypothesisInput:
    """The map from the states the actor and critics see to the states the hypothesis model reads, where the two
    differ (--hypothesis-input-scale): ``steps``, each a map (with ``centre`` and ``half_range``) and whether to
    undo it (``raw``) or apply it, in order. Takes numpy arrays (the adaptive wrapper's tuples) and torch tensors
    (replay batches, on their own device), in float32; an ObsNormalization is read at each call, so that a map
    made before its statistics were fitted follows them."""

    def __init__(self, *steps: tuple[BoundedObsScaling, bool]):
        self.steps = steps

    def __call__(self, s):
        for scaling, to_raw in self.steps:
            if not isinstance(s, torch.Tensor):
                s = scaling.own_inverse(s) if to_raw else scaling.own(s)
                continue
            centre, half_range = (torch.as_tensor(x, device=s.device) for x in (scaling.centre, scaling.half_range))
            s = s * half_range + centre if to_raw else (s - centre) / half_range
        return s


def hypothesis_input(space: gym.spaces.Box, scale_bounded_obs: bool, choice: str,
                     networks_map: BoundedObsScaling | None = None) -> HypothesisInput | None:
    """The map of --hypothesis-input-scale ``choice`` ("same", "raw" or "scaled") for networks that see ``space``'s
    states scaled or not (``scale_bounded_obs``) and, with --normalize-obs, standardised (``networks_map``, an
    ObsNormalization); None where M reads what the networks see: "same", and every choice on a space without a
    dimension with both bounds finite (as MuJoCo's) unless the states are standardised. "raw": the env's states;
    "scaled": the --scale-bounded-obs map of them."""
    bounded = obs_scaling(space, True)
    if isinstance(networks_map, ObsNormalization):
        if choice == "same":
            return None
        steps = [(networks_map, True)]
        if bounded is not None and (choice == "raw") == scale_bounded_obs:
            steps.append((bounded, choice == "raw"))  # undo the scaling the networks see, or apply the one they don't
        return HypothesisInput(*steps)
    if choice == "same" or bounded is None or (choice == "scaled") == scale_bounded_obs:
        return None
    return HypothesisInput((bounded, scale_bounded_obs))


class Inputs:
    """What an online run's envs give its agent, from its flags: gym.make's ``env_kwargs`` (--bias-scheme's training
    start range, which every evaluation reset's ``eval_options`` override), the map of the states the buffer and the
    networks read (``obs``: --scale-bounded-obs, --normalize-obs; None: raw states) and of the states M reads
    (``hypothesis``: --hypothesis-input-scale; None: the networks' states). ``make(env_id)`` is gym.make with the
    kwargs, wrapped in the ``obs`` map."""

    def __init__(self, env_kwargs: dict, eval_options: dict | None, obs: BoundedObsScaling | None,
                 hypothesis: HypothesisInput | None):
        self.env_kwargs, self.eval_options, self.obs, self.hypothesis = env_kwargs, eval_options, obs, hypothesis

    def make(self, env_id: str, **kwargs) -> gym.Env:
        env = gym.make(env_id, **self.env_kwargs, **kwargs)
        return env if self.obs is None else self.obs.wrap(env)


def run_inputs(space: gym.spaces.Box, args, saved_normalization: dict | None = None) -> Inputs:
    """The Inputs of an online script's flags (--bias-scheme, --scale-bounded-obs, --normalize-obs with a model
    file's ``saved_normalization`` statistics, --hypothesis-input-scale) for an env of observation ``space``."""
    obs = obs_map(space, args.scale_bounded_obs, args.normalize_obs, saved_normalization)
    return Inputs(bias_scheme_kwargs(args.bias_scheme), bias_scheme_eval_options(args.bias_scheme), obs,
                  hypothesis_input(space, args.scale_bounded_obs, args.hypothesis_input_scale, obs))
