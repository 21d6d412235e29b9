"""MultiNormEnv: the paper's 1-D case-study environment (Sec. 2.1, Appendix A.4)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

STATE_LOW, STATE_HIGH = 0.0, 600.0
ACTION_BOUND = 6.0
PEAK_SPACING = 120.0
# c_k of the six Gaussian bumps centred at 0, 120, ..., 600 (the paper's Theta).
PEAK_WEIGHTS = (-81.0, -27.0, 3.0, -9.0, 27.0, -81.0)
GLOBAL_MAXIMUM = 480.0
LOCAL_MAXIMUM = 240.0  # the only other state with a positive reward peak (+0.060)


def multinorm_reward(next_state: np.ndarray | float, width: float = 20.0) -> np.ndarray:
    """Reward of reaching ``next_state``: sum_k c_k * pdf(s'; 120 k, 20).

    ``width`` is the standard deviation in the exponent. The normaliser always uses 20, as in
    the paper's formula; ``width=15`` gives the paper's text, 20 (the default) the authors' code.
    """
    s = np.asarray(next_state, dtype=np.float64)
    reward = np.zeros_like(s)
    for k, c in enumerate(PEAK_WEIGHTS):
        z = (s - PEAK_SPACING * k) / width
        reward += c / (20.0 * math.sqrt(2.0 * math.pi)) * np.exp(-0.5 * z * z)
    return reward


# The bias scheme (Sec. 2.3): training episodes start in U(200, 260) (gym.make's kwargs), evaluation episodes still
# from U(0, 600) (reset's options, which override the start range for one episode). The agent scripts' --bias-scheme
# makes their envs so, sets the warm-up actions to zero and drops the exploration noise.
BIAS_SCHEME = {"make": {"init_range": (200.0, 260.0)}, "evaluation_reset": {"init_range": (STATE_LOW, STATE_HIGH)}}

VALUE_GRID = np.linspace(STATE_LOW, STATE_HIGH, 601)


def value_curve(q: Callable[[np.ndarray, np.ndarray], np.ndarray], grid: np.ndarray = VALUE_GRID):
    """The paper's value monitoring (Fig. 3 and 6): for each s' of ``grid``, the mean of Q(s' - 1, +1)
    and Q(s' + 1, -1), the two unit steps that land on s', then min-max normalised to [0, 1].

    ``q(states, actions)`` takes two (N, 1) float32 arrays and returns N values (for twin critics,
    min(Q1, Q2)). Returns (raw values, normalised values), float64.

    Example:
        >>> raw, normalised = value_curve(lambda s, a: -np.abs(s + a - 480.0).reshape(-1))
        >>> float(VALUE_GRID[normalised.argmax()]), float(normalised.min())
        (480.0, 0.0)
    """
    s = np.asarray(grid, dtype=np.float32).reshape(-1, 1)
    ones = np.ones_like(s)
    left = np.asarray(q(s - 1, ones), dtype=np.float64).reshape(-1)
    right = np.asarray(q(s + 1, -ones), dtype=np.float64).reshape(-1)
    values = (left + right) / 2
    span = values.max() - values.min()
    return values, (values - values.min()) / span if span > 0 else np.zeros_like(values)


def _check_range(init_range: Any, where: str) -> tuple[float, float]:
    try:
        low, high = (float(v) for v in init_range)
    except (TypeError, ValueError):
        raise ValueError(
            f"{where} must be a pair (low, high) of numbers, got {init_range!r}."
        ) from None
    if not (STATE_LOW <= low < high <= STATE_HIGH):
        raise ValueError(
            f"{where} must satisfy {STATE_LOW:g} <= low < high <= {STATE_HIGH:g}, "
            f"got ({low:g}, {high:g})."
        )
    return low, high


class MultiNormEnv(gym.Env):
    """A point on [0, 600] that moves by its action; the reward is a sum of six Gaussian bumps.

    * Observation: ``Box(0, 600, (1,), float32)``, the position s.
    * Action: ``Box(-6, 6, (1,), float32)``; s' = s + a (the action is clipped to its box).
    * Reward: :func:`multinorm_reward` of s': about +0.539 at 480 (global maximum), +0.060 at
      240, -0.54 at 120, -0.18 at 360, -1.62 at 0 and 600.
    * Termination when s' leaves [0, 600]; the returned observation is then clipped to the
      boundary so that it stays in the observation space (the reward is that of the true s').
      Truncation after 100 steps comes from the ``TimeLimit`` that ``gym.make`` adds.
    * Initial state: U(init_range), U(0, 600) by default (non-bias scheme); the bias scheme uses
      ``init_range=(200, 260)``. ``reset(options={"init_range": (low, high)})`` overrides it for
      one episode, e.g. to evaluate from U(0, 600) an agent trained under bias.

    Example:
        >>> import gymnasium as gym, envs
        >>> env = gym.make("MultiNormEnv-v0", init_range=(200, 260))
        >>> obs, info = env.reset(seed=0)
        >>> bool(200 <= obs[0] <= 260)
        True
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        init_range: tuple[float, float] = (STATE_LOW, STATE_HIGH),
        reward_width: float = 20.0,
        render_mode: str | None = None,
    ):
        self.init_range = _check_range(init_range, "init_range")
        if not (isinstance(reward_width, (int, float)) and reward_width > 0):
            raise ValueError(f"reward_width must be a positive number, got {reward_width!r}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or 'rgb_array', got {render_mode!r}."
            )
        self.reward_width = float(reward_width)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(STATE_LOW, STATE_HIGH, (1,), np.float32)
        self.action_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, (1,), np.float32)
        self.state = 0.0
        self._frame_background: np.ndarray | None = None

    def _obs(self) -> np.ndarray:
        return np.array([min(max(self.state, STATE_LOW), STATE_HIGH)], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        low, high = self.init_range
        if options and "init_range" in options:
            low, high = _check_range(options["init_range"], "options['init_range']")
        # Round through float32 so that the internal state equals the observation exactly.
        self.state = float(np.float32(self.np_random.uniform(low, high)))
        return self._obs(), {}

    def step(self, action):
        a = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], -ACTION_BOUND, ACTION_BOUND))
        self.state = float(np.float32(self.state + a))
        reward = float(multinorm_reward(self.state, self.reward_width))
        terminated = not (STATE_LOW <= self.state <= STATE_HIGH)
        return self._obs(), reward, terminated, False, {}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        height, width = 200, 600
        if self._frame_background is None:
            frame = np.full((height, width, 3), 255, dtype=np.uint8)
            xs = np.arange(width) + 0.5
            rewards = multinorm_reward(xs, self.reward_width)
            lo, hi = float(rewards.min()), float(rewards.max())
            rows = ((hi - rewards) / (hi - lo) * (height - 21) + 10).astype(int)
            zero_row = int((hi - 0.0) / (hi - lo) * (height - 21) + 10)
            frame[zero_row, :] = (200, 200, 200)
            for x in range(width - 1):  # connect neighbouring points so the curve has no gaps
                top, bottom = sorted((rows[x], rows[x + 1]))
                frame[top : bottom + 1, x] = (40, 90, 200)
            self._frame_background = frame
        frame = self._frame_background.copy()
        x = int(min(max(self.state, STATE_LOW), STATE_HIGH - 1))
        frame[:, max(x - 2, 0) : x + 3] = (220, 40, 40)
        return frame
