"""Evaluation: deterministic episodes of a policy (``evaluation_episodes``), an online actor's evaluation in an env
it is handed (``evaluate_actor``), the critics read as a function of numpy states (``value_reader``), and a model
file opened for --evaluate-model (``ModelFile``)."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
from cleanrl_alh.plumbing.checkpoints import load_checkpoint, load_weights, saved_args
from cleanrl_alh.plumbing.env_ids import bias_scheme_kwargs, check_env_spaces
from cleanrl_alh.plumbing.obs_maps import BoundedObsScaling, hypothesis_input, obs_map


def training_device(cuda: bool) -> torch.device:
    """The GPU where one is available and --cuda is on, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() and cuda else "cpu")


def split_observation(env: gym.Env) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]:
    """obs -> (s, h') for the observations of ``env``: its HypothesisObservationWrapper's ``split`` (the one split
    of [s, h']), or (obs, None) for an env without hypotheses."""
    return env.split if isinstance(env, HypothesisObservationWrapper) else (lambda o: (o, None))


def evaluation_episodes(env: gym.Env, act: Callable, n_episodes: int, seed: int, options: dict | None = None,
                        capture_states: bool = False, scaling: BoundedObsScaling | None = None):
    """Episodes of the policy ``act(s, h')`` (numpy in, the action to execute out; h' is None without hypotheses) in
    ``env``, reset with the seeds seed, seed + 1, ... and ``options``; the observations of a
    HypothesisObservationWrapper are split into s and h'. ``env`` is closed at the end.

    Returns (returns, episodes, last h'): with ``capture_states``, one record per episode of its raw states (mapped
    back with ``scaling``, the run's input map), executed actions and the norms of the h' each action was chosen
    with (eval_outputs.write_eval_states' "states", "actions", "h_norms"), else None per episode."""
    raw = (lambda x: x) if scaling is None else scaling.raw
    split = split_observation(env)
    returns, episodes, last_h = [], [], None
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode, options=options)
        s, h = split(obs)
        done, episode_return = False, 0.0
        trace = {"states": [raw(s)], "actions": [], "h_norms": []}
        while not done:
            action = act(s, h)
            if capture_states:
                trace["actions"].append(action)
                if h is not None:
                    trace["h_norms"].append(np.linalg.norm(h))
            obs, reward, terminated, truncated, _ = env.step(action)
            s, h = split(obs)
            episode_return += float(reward)
            trace["states"].append(raw(s))
            done = terminated or truncated
        returns.append(episode_return)
        episodes.append({k: np.stack(v) for k, v in trace.items() if v} if capture_states else None)
        if h is not None:
            last_h = h.copy()
    env.close()
    return returns, episodes, last_h


def evaluate_actor(env: gym.Env, actor: torch.nn.Module, device, n_episodes: int, eval_seed: int,
                   options: dict | None = None, capture_states: bool = False,
                   scaling: BoundedObsScaling | None = None, act: Callable | None = None, clip: bool = True):
    """An online script's evaluation: deterministic episodes (``evaluation_episodes``) of ``actor`` in ``env``, a
    fresh env that the script made for it (with hypotheses: h' starting at the live h_0 and adapting as the script's
    flags say). ``act(s, h)`` (default: ``actor`` itself) gives the actions of a batch of states, clipped to the
    action space's bounds unless ``clip`` is False; ``scaling``: the run's input map, or None."""
    low, high, act = env.action_space.low, env.action_space.high, act or actor

    @torch.no_grad()
    def policy(s, h):
        s = torch.as_tensor(s, dtype=torch.float32, device=device).unsqueeze(0)
        h = None if h is None else torch.as_tensor(h, device=device).unsqueeze(0)
        action = act(s, h)[0].cpu().numpy()
        return action.clip(low, high) if clip else action

    actor.eval()
    results = evaluation_episodes(env, policy, n_episodes, eval_seed, options, capture_states, scaling)
    actor.train()
    return results


def value_reader(q: Callable, h: torch.Tensor | None, device, scaling: BoundedObsScaling | None = None) -> Callable:
    """``q(s, a, h)`` (tensors) as a function of numpy raw states and actions, without gradients: what a value curve
    reads. ``h``: one hypothesis given to every row, or None; ``scaling``: the run's input map, applied to the
    states first, or None."""
    def values(s, a):
        with torch.no_grad():
            s = s if scaling is None else scaling(s)
            s, a = (torch.as_tensor(x, dtype=torch.float32, device=device) for x in (s, a))
            hs = None if h is None else h.to(device).reshape(1, -1).expand(len(s), -1)
            return q(s, a, hs).cpu().numpy()
    return values


def evaluation_mode(model: HypothesisModel | None, adaptation: bool) -> str:
    return "no hypothesis" if model is None else ("adaptive h'" if adaptation else "fixed h_0")


class ModelFile:
    """An online script's model file (--save-model), opened for --evaluate-model: tensors only (weights_only=True),
    with the file's own flags (``args``: --eval-episodes, --adaptation and --seed from the command line
    ``given``), its spaces, its hypothesis model (or None) and input maps. The script builds its actor from
    ``args``, ``load``s the weights into it and evaluates; ``report`` prints the result."""

    def __init__(self, given, args_class, script: str, learner: str):
        self.path, self.script = given.evaluate_model, script
        self.ckpt = load_checkpoint(self.path, script)
        self.args = saved = saved_args(args_class, self.ckpt, eval_episodes=given.eval_episodes,
                                       adaptation=given.adaptation, seed=given.seed, evaluate_model=self.path)
        self.device = training_device(given.cuda)
        obs_space, self.action_space = check_env_spaces(saved.env_id, bias_scheme_kwargs(saved.bias_scheme), learner)
        self.obs_dim = obs_space.shape[0]
        self.model = None
        if saved.hypothesis:
            self.model = HypothesisModel(self.obs_dim, self.action_space.shape[0], hypothesis_dim=saved.hypothesis_dim,
                                         hidden_dim=saved.hypothesis_hidden_dim).to(self.device)
        self.scaling = obs_map(obs_space, saved.scale_bounded_obs, saved.normalize_obs,
                               self.ckpt.get("obs_normalization"))
        self.hypothesis_input = hypothesis_input(obs_space, saved.scale_bounded_obs, saved.hypothesis_input_scale,
                                                 self.scaling)

    def load(self, actor: torch.nn.Module) -> None:
        load_weights(self.path, self.script, self.ckpt, {"actor": actor, "hypothesis_model": self.model})

    def report(self, returns: list[float]) -> list[float]:
        print(f"{self.path}: {self.args.env_id}, {len(returns)} episodes, "
              f"{evaluation_mode(self.model, self.args.adaptation)}: "
              f"mean return {np.mean(returns):.2f} +- {np.std(returns):.2f}")
        return returns
