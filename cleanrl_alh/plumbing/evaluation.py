"""Evaluation: deterministic episodes of a policy (``evaluation_episodes``), an actor's evaluation in an env it is
handed (``evaluate_actor``), and the critics read as a function of numpy states (``value_reader``)."""

from __future__ import annotations

import functools
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from alh_wrappers import HypothesisObservationWrapper
from cleanrl_alh.plumbing.obs_maps import BoundedObsScaling, Inputs


def evaluation_episodes(env: gym.Env, act: Callable, n_episodes: int, seed: int, options: dict | None = None,
                        capture_states: bool = False, scaling: BoundedObsScaling | None = None):
    """Episodes of the policy ``act(s, h')`` (numpy in, the action to execute out; h' is None without hypotheses) in
    ``env``, reset with the seeds seed, seed + 1, ... and ``options``; the observations of a
    HypothesisObservationWrapper are split into s and h'. ``env`` is closed at the end.

    Returns (returns, episodes, last h'): with ``capture_states``, one record per episode of its raw states (mapped
    back with ``scaling``, the run's input map), executed actions and the norms of the h' each action was chosen
    with (eval_outputs.write_eval_states' "states", "actions", "h_norms"), else None per episode."""
    raw = (lambda x: x) if scaling is None else scaling.raw
    split = env.split if isinstance(env, HypothesisObservationWrapper) else (lambda o: (o, None))  # [s, h'], or s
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
                   inputs: Inputs | None = None, capture_states: bool = False, act: Callable | None = None,
                   clip: bool = True):
    """A script's evaluation: deterministic episodes (``evaluation_episodes``) of ``actor`` in ``env``, a fresh env
    that the script made for it (with hypotheses: h' starting at the live h_0 and adapting as the script's flags
    say), reset with ``inputs``' evaluation options and its states mapped back to raw ones by its obs map (an online
    run's ``obs_maps.Inputs``; None: no options, raw states). ``act(s, h)`` (default: ``actor`` itself) gives the
    actions of a batch of states, clipped to the action space's bounds unless ``clip`` is False."""
    low, high, act = env.action_space.low, env.action_space.high, act or actor
    options, scaling = (None, None) if inputs is None else (inputs.eval_options, inputs.obs)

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


def value_reader(critics: list[Callable], h: torch.Tensor | None, device,
                 scaling: BoundedObsScaling | None = None) -> Callable:
    """The smallest of the ``critics``' q(s, a, h) (tensors; one critic: its own) as a function of numpy raw states
    and actions, without gradients: what a value curve reads (TD3's and SAC's min(Q1, Q2)). ``h``: one hypothesis
    given to every row, or None; ``scaling``: the run's input map, applied to the states first, or None."""
    def values(s, a):
        with torch.no_grad():
            s = s if scaling is None else scaling(s)
            s, a = (torch.as_tensor(x, dtype=torch.float32, device=device) for x in (s, a))
            hs = None if h is None else h.to(device).reshape(1, -1).expand(len(s), -1)
            return functools.reduce(torch.min, [q(s, a, hs) for q in critics]).cpu().numpy()
    return values
