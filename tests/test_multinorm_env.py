import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs import MultiNormEnv, multinorm_reward
from tests.conftest import check_env_strict


def test_check_env_passes_with_only_the_documented_action_space_warning():
    # the unwrapped env made by gym.make carries the spec that check_env needs for its render checks
    check_env_strict(gym.make("MultiNormEnv-v0").unwrapped, allowed=[".*symmetric and normalized space.*"])
    check_env_strict(gym.make("MultiNormEnv-v0", render_mode="rgb_array").unwrapped,
                     allowed=[".*symmetric and normalized space.*"])


@pytest.mark.parametrize(
    "state, expected",
    [(480, 0.539), (240, 0.060), (120, -0.539), (360, -0.180), (0, -1.616), (600, -1.616)],
)
def test_reward_peaks_match_spec(state, expected):
    assert multinorm_reward(state) == pytest.approx(expected, abs=5e-4)


def test_paper_exponent_width_is_an_option():
    # With 15 in the exponent the peak height is unchanged (the normaliser keeps 20) but it is narrower.
    assert multinorm_reward(480, width=15.0) == pytest.approx(multinorm_reward(480), abs=1e-6)
    assert multinorm_reward(500, width=15.0) < multinorm_reward(500)
    expected = 27 / (20 * np.sqrt(2 * np.pi)) * np.exp(-0.5 * (20 / 15) ** 2)
    assert multinorm_reward(500, width=15.0) == pytest.approx(expected, abs=1e-6)


def test_spaces_and_transition():
    env = MultiNormEnv()
    assert env.observation_space == gym.spaces.Box(0, 600, (1,), np.float32)
    assert env.action_space == gym.spaces.Box(-6, 6, (1,), np.float32)
    obs, _ = env.reset(seed=3)
    obs2, reward, terminated, truncated, _ = env.step(np.array([2.5], np.float32))
    assert obs2[0] == pytest.approx(obs[0] + 2.5, abs=1e-4)
    assert reward == pytest.approx(float(multinorm_reward(obs2[0])), abs=1e-6)
    assert not terminated and not truncated
    # actions beyond the box are clipped to it
    obs3, *_ = env.step(np.array([100.0], np.float32))
    assert obs3[0] == pytest.approx(obs2[0] + 6.0, abs=1e-4)


def test_terminates_on_leaving_the_range():
    env = MultiNormEnv()
    env.reset(seed=0, options={"init_range": (3.0, 4.0)})
    steps = 0
    while True:
        before = env.state
        obs, reward, terminated, truncated, _ = env.step(np.array([-1.0], np.float32))
        steps += 1
        if terminated:
            break
        assert obs[0] >= 0
    assert steps in (4, 5)
    assert obs[0] == 0.0 and env.observation_space.contains(obs)
    assert not truncated
    # the last reward is that of the true s' below 0, though the observation is clipped to the box
    assert before - 1.0 < 0 and reward == float(multinorm_reward(np.float32(before - 1.0)))
    assert reward != float(multinorm_reward(0.0))  # not the reward of the clipped observation


def test_gym_make_truncates_at_step_100_and_not_before():
    env = gym.make("MultiNormEnv-v0", init_range=(299.0, 301.0))
    env.reset(seed=1)
    for step in range(1, 101):
        action = np.array([1.0 if step % 2 else -1.0], np.float32)  # oscillate, never leave the range
        _, _, terminated, truncated, _ = env.step(action)
        assert not terminated
        assert truncated == (step == 100)


def test_gym_make_works_without_prior_import_and_with_the_module_prefix():
    env = gym.make("envs:MultiNormEnv-v0")
    obs, _ = env.reset(seed=0)
    assert 0 <= obs[0] <= 600
    assert env.spec.max_episode_steps == 100


def test_module_prefix_registers_in_a_fresh_interpreter():
    code = ("import gymnasium as gym; obs, _ = gym.make('envs:MultiNormEnv-v0').reset(seed=0); "
            "assert 0 <= obs[0] <= 600; print(obs)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_same_seed_same_trajectory():
    def rollout(seed):
        env = gym.make("MultiNormEnv-v0")
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        states = [obs[0]]
        for _ in range(50):
            obs, *_ = env.step(env.action_space.sample())
            states.append(obs[0])
        return np.array(states)

    np.testing.assert_array_equal(rollout(7), rollout(7))
    assert not np.array_equal(rollout(7), rollout(8))


def test_initial_range_constructor_and_reset_override():
    env = MultiNormEnv(init_range=(200, 260))
    starts = [env.reset(seed=s)[0][0] for s in range(50)]
    assert min(starts) >= 200 and max(starts) <= 260
    overridden = [env.reset(seed=s, options={"init_range": (0, 600)})[0][0] for s in range(50)]
    assert min(overridden) < 200 or max(overridden) > 260
    # the override lasts one episode only
    assert 200 <= env.reset(seed=99)[0][0] <= 260


@pytest.mark.parametrize("bad", [(300, 300), (260, 200), (-1, 10), (0, 700), "abc", (1,)])
def test_bad_initial_range_is_a_clear_value_error(bad):
    with pytest.raises(ValueError, match="init_range"):
        MultiNormEnv(init_range=bad)
    with pytest.raises(ValueError, match="init_range"):
        MultiNormEnv().reset(options={"init_range": bad})


def test_bad_reward_width_and_render_mode():
    with pytest.raises(ValueError, match="reward_width"):
        MultiNormEnv(reward_width=0)
    with pytest.raises(ValueError, match="render_mode"):
        MultiNormEnv(render_mode="human")


def test_render_draws_curve_and_position():
    env = MultiNormEnv(render_mode="rgb_array")
    env.reset(seed=0, options={"init_range": (100, 101)})
    frame = env.render()
    assert frame.shape == (200, 600, 3) and frame.dtype == np.uint8
    red = (frame[:, :, 0] == 220) & (frame[:, :, 1] == 40)
    assert red[:, 100].all() and not red[:, 300].any()
    assert (frame == (40, 90, 200)).all(axis=-1).sum() > 600  # the reward curve


def test_global_maximum_constant():
    assert envs.GLOBAL_MAXIMUM == 480.0
    grid = np.linspace(0, 600, 6001)
    assert grid[np.argmax(multinorm_reward(grid))] == pytest.approx(480.0, abs=0.1)


def test_local_maximum_constant_is_the_other_positive_peak():
    assert envs.LOCAL_MAXIMUM == 240.0
    grid = np.linspace(0, 600, 6001)
    reward = multinorm_reward(grid)
    peaks = grid[1:-1][(reward[1:-1] > reward[:-2]) & (reward[1:-1] > reward[2:]) & (reward[1:-1] > 0)]
    np.testing.assert_allclose(peaks, [240.0, 480.0], atol=0.1)  # local maxima with a positive reward
