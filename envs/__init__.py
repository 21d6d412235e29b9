"""Environments of the ALH paper. Importing this package registers ``MultiNormEnv-v0``."""

from gymnasium.envs.registration import register, registry

from envs.multinorm import GLOBAL_MAXIMUM, LOCAL_MAXIMUM, VALUE_GRID, MultiNormEnv, multinorm_reward, value_curve

__all__ = ["GLOBAL_MAXIMUM", "LOCAL_MAXIMUM", "VALUE_GRID", "MultiNormEnv", "multinorm_reward", "value_curve"]

if "MultiNormEnv-v0" not in registry:
    register(
        id="MultiNormEnv-v0",
        entry_point="envs.multinorm:MultiNormEnv",
        max_episode_steps=100,
    )
