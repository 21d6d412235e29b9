"""The episodes a dataset is made of: collected on the env by uniform random actions or by a saved td3_alh.py policy
with Gaussian noise, split out of a td3_alh.py replay buffer, or read back from a stored dataset."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import torch
from minari.data_collector import EpisodeBuffer

from experiments.offline.d4rl import KINDS
from experiments.shared.runs import open_model


@dataclass
class Episode:
    """One episode as Minari stores it: T actions, rewards and flags, and T + 1 observations, the
    last being the true final observation s_T (never the next episode's first state)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray

    def to_buffer(self, observation_space: gym.spaces.Box, action_space: gym.spaces.Box) -> EpisodeBuffer:
        """Minari's episode buffer, in the dtypes of the env's spaces (the replay buffer holds float32
        observations; Hopper's space says float64), so that datasets of one env concatenate cleanly."""
        return EpisodeBuffer(observations=np.asarray(self.observations, observation_space.dtype),
                             actions=np.asarray(self.actions, action_space.dtype),
                             rewards=np.asarray(self.rewards, np.float64),
                             terminations=np.asarray(self.terminations, bool),
                             truncations=np.asarray(self.truncations, bool))


def collection_seed(seed: int, kind: str) -> int:
    """The env and noise seed of one collected kind: far from the behaviour run's own training and
    evaluation seeds (seed, seed + 100_000 + step), and different for every kind."""
    return seed + 1_000_000 * (1 + KINDS.index(kind))


def collect_episodes(env_id: str, size: int, seed: int, policy: Callable[[np.ndarray], np.ndarray] | None = None,
                     noise: float = 0.0) -> list[Episode]:
    """Full episodes on ``gym.make(env_id)`` until ``size`` transitions, the last one cut there and
    marked truncated. ``policy`` None acts uniformly at random; otherwise its deterministic action
    plus Gaussian noise of ``noise`` x the action scale, clipped to the action bounds.

    The env resets with ``seed`` once and the actions draw from one generator seeded with ``seed``,
    so a collection can be replayed exactly."""
    env = gym.make(env_id)
    low, high = env.action_space.low, env.action_space.high
    noise_std = noise * (high - low) / 2.0
    rng = np.random.default_rng(seed)
    episodes, total = [], 0
    while total < size:
        obs, _ = env.reset(seed=None if episodes else seed)
        observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
        done = False
        while not done:
            if policy is None:
                action = rng.uniform(low, high)
            else:
                action = np.clip(policy(obs) + rng.normal(0.0, noise_std), low, high)
            action = action.astype(env.action_space.dtype)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += 1
            truncated = bool(truncated or (total == size and not terminated))
            for values, value in [(observations, obs), (actions, action), (rewards, reward),
                                  (terminations, terminated), (truncations, truncated)]:
                values.append(value)
            done = terminated or truncated
        episodes.append(Episode(np.stack(observations), np.stack(actions), np.asarray(rewards, np.float64),
                                np.asarray(terminations, bool), np.asarray(truncations, bool)))
    env.close()
    return episodes


def split_replay_buffer(data: Mapping[str, np.ndarray | torch.Tensor]) -> list[Episode]:
    """The rows of a td3_alh.py replay buffer (obs, next_obs, actions, rewards, dones, in insertion
    order) as episodes.

    An episode ends after row i when dones[i] (a termination: the buffer's dones hold terminations
    only) or when next_obs[i] is not obs[i + 1]: the vector env autoreset, so the next row starts a
    new episode and the end was a truncation. The last row ends a truncated episode unless it is a
    termination. Each episode's last observation is next_obs of its last row: the buffer stores the
    true final observation there, not the reset state."""
    obs, next_obs, actions, rewards, dones = (np.asarray(data[k]) for k in
                                              ("obs", "next_obs", "actions", "rewards", "dones"))
    dones = dones.reshape(-1).astype(bool)
    rewards = rewards.reshape(-1)
    restarts = np.append(np.any(next_obs[:-1] != obs[1:], axis=1), True)
    ends = np.flatnonzero(dones | restarts)
    episodes, start = [], 0
    for end in ends:
        rows = slice(start, end + 1)
        terminations = dones[rows].copy()
        truncations = np.zeros_like(terminations)
        truncations[-1] = not terminations[-1]
        episodes.append(Episode(np.concatenate([obs[rows], next_obs[end:end + 1]]), actions[rows], rewards[rows],
                                terminations, truncations))
        start = end + 1
    return episodes


def episodes_of(dataset: minari.MinariDataset) -> list[Episode]:
    """A stored dataset's episodes, e.g. to assemble medium-expert from the medium and expert datasets."""
    return [Episode(e.observations, e.actions, e.rewards, e.terminations, e.truncations)
            for e in dataset.iterate_episodes()]


def load_policy(model_path: Path, env_id: str) -> Callable[[np.ndarray], np.ndarray]:
    """The deterministic action of a saved td3_alh.py model (``--save-model``) in ``env_id``, on the CPU.

    The model file is opened through td3_alh.py's public door (experiments.shared.runs.open_model), so the behaviour
    policy is exactly the network the run trained and evaluated; a model file holds tensors only and loads with
    weights_only=True."""
    file = open_model(model_path)
    if file.args.env_id != env_id:
        raise RuntimeError(f"{model_path} holds a policy of {file.args.env_id}, not of {env_id}.")
    actor = file.actor.eval()

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return actor(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()

    return act
