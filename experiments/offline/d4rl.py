"""The D4RL conventions the made datasets follow: their environments and kinds, their ids, and D4RL's reference
returns, which give the normalised score (docs/design.md#offline-setting)."""

from __future__ import annotations

ENV_NAMES = {"Hopper-v4": "hopper", "HalfCheetah-v4": "halfcheetah", "Walker2d-v4": "walker2d"}
# D4RL's reference returns (random, expert) of the normalised score, as in docs/design.md#offline-setting.
REF_RETURNS = {"Hopper-v4": (-20.272305, 3234.3), "HalfCheetah-v4": (-280.178953, 12135.0),
               "Walker2d-v4": (1.629008, 4592.3)}
KINDS = ["random", "medium", "medium-replay", "expert", "medium-expert"]


def dataset_id(namespace: str, env_id: str, kind: str) -> str:
    """``alh-small/hopper/medium-v0``: the namespace carries the budget, so datasets never collide."""
    return f"{namespace}/{ENV_NAMES[env_id]}/{kind}-v0"


def normalised_score(env_id: str, episode_return: float) -> float:
    """D4RL's normalised score: 0 for the random reference return, 100 for the expert one."""
    low, high = REF_RETURNS[env_id]
    return 100.0 * (episode_return - low) / (high - low)
