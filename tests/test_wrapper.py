import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401
from alh_wrappers import HypothesisModel, HypothesisObservationWrapper, normalize
from tests.conftest import UNAVOIDABLE_CHECK_ENV_WARNINGS, check_env_strict


@pytest.fixture
def model():
    torch.manual_seed(0)
    m = HypothesisModel(obs_dim=1, action_dim=1, hypothesis_dim=8, hidden_dim=16)
    with torch.no_grad():
        m.h0.copy_(torch.linspace(-0.5, 0.5, 8))  # a non-zero h_0, so that resets are visible
    return m


def test_observation_space_and_reset_gives_live_h0(model):
    env = HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model)
    assert env.observation_space.shape == (9,) and env.observation_space.dtype == np.float32
    assert env.observation_space.low[0] == 0 and env.observation_space.high[0] == 600
    with torch.no_grad():
        model.h0.mul_(2.0)  # changed after the wrapper was built: reset must read the live value
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[1:], model.h0.detach().numpy())
    assert obs[0] == gym.make("MultiNormEnv-v0").reset(seed=0)[0][0]  # the env's own s, then h'
    assert obs[0] == env.state[0] and env.split(obs)[0] == env.state


def test_adaptive_hypothesis_follows_hand_computed_sequence(model):
    env = HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model, adaptive=True)
    obs, _ = env.reset(seed=1)
    h = model.h0.detach().clone()
    actions = [1.5, -2.0, 0.25, 6.0, -6.0]
    for a in actions:
        s = obs[0]
        obs, reward, *_ = env.step(np.array([a], np.float32))
        x = torch.tensor([s, a, reward], dtype=torch.float32)
        with torch.no_grad():
            h = normalize(h + normalize(model.encoder(x)))
        np.testing.assert_allclose(obs[1:], h.numpy(), atol=1e-6)
        assert np.linalg.norm(obs[1:]) == pytest.approx(1.0, abs=1e-5)
    # a new episode starts again from h_0
    obs, _ = env.reset(seed=2)
    np.testing.assert_array_equal(obs[1:], model.h0.detach().numpy())


def test_non_adaptive_hypothesis_stays_the_live_h0(model):
    env = HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model, adaptive=False)
    env.reset(seed=0)
    for _ in range(3):
        with torch.no_grad():
            model.h0.add_(0.1)
        obs, *_ = env.step(np.array([1.0], np.float32))
        np.testing.assert_array_equal(obs[1:], model.h0.detach().numpy())


def test_check_env_on_wrapped_multinorm(model):
    check_env_strict(HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model),
                     allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS)


def test_check_env_on_wrapped_hopper():
    env = gym.make("Hopper-v4")
    model = HypothesisModel.for_env(env, hidden_dim=32)
    # Hopper's own observation space is unbounded, and rendering needs an OpenGL context we lack in CI.
    check_env_strict(HypothesisObservationWrapper(env, model), allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS,
                     skip_render_check=True)


def _vector(model, mode):
    # sub-env 0 starts near 0 and leaves the range within two steps of -6; sub-env 1 stays inside
    fns = [lambda: HypothesisObservationWrapper(gym.make("MultiNormEnv-v0", init_range=(3, 4)), model),
           lambda: HypothesisObservationWrapper(gym.make("MultiNormEnv-v0", init_range=(300, 301)), model)]
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)


@pytest.mark.parametrize("mode", [gym.vector.AutoresetMode.SAME_STEP, gym.vector.AutoresetMode.NEXT_STEP])
def test_vector_env_resets_hypothesis_of_exactly_the_sub_env_that_reset(model, mode):
    venv = _vector(model, mode)
    h0 = model.h0.detach().numpy()
    obs, _ = venv.reset(seed=0)
    np.testing.assert_array_equal(obs[:, 1:], np.stack([h0, h0]))
    actions = np.array([[-6.0], [1.0]], np.float32)
    for _ in range(10):
        obs, _, terminated, truncated, infos = venv.step(actions)
        if terminated[0]:
            break
    assert terminated[0] and not terminated[1]
    if mode == gym.vector.AutoresetMode.SAME_STEP:
        # the returned observation is already the new episode's: h' is back to h_0 for sub-env 0 only
        np.testing.assert_array_equal(obs[0, 1:], h0)
        assert not np.allclose(infos["final_obs"][0][1:], h0)
    else:
        assert not np.allclose(obs[0, 1:], h0)  # the final observation, adapted
        obs, *_ = venv.step(actions)  # the reset step
        np.testing.assert_array_equal(obs[0, 1:], h0)
    assert not np.allclose(obs[1, 1:], h0)
    assert np.linalg.norm(obs[1, 1:]) == pytest.approx(1.0, abs=1e-5)


def test_async_vector_env_is_refused_with_a_clear_error(model):
    """Its workers hold copies of the model made in this process: their first reset refuses, and AsyncVectorEnv
    raises that error here, in the main process."""
    fn = lambda: HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model)  # noqa: E731
    vector_env = gym.vector.AsyncVectorEnv([fn, fn])
    with pytest.raises(RuntimeError, match=r"another process than its hypothesis model's \(.*SyncVectorEnv"), \
            warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium warns about the worker it shuts down
        vector_env.reset(seed=0)
    vector_env.close(terminate=True)
    # in the process that made the model, the same wrapper runs
    assert fn().reset(seed=0)[0].shape == (1 + model.hypothesis_dim,)


def test_wrapping_a_vector_env_is_refused(model):
    venv = gym.vector.SyncVectorEnv([lambda: gym.make("MultiNormEnv-v0")])
    with pytest.raises(TypeError, match="SyncVectorEnv"):
        HypothesisObservationWrapper(venv, model)


def test_mismatched_model_and_non_box_env_are_refused(model):
    with pytest.raises(ValueError, match="built for"):
        HypothesisObservationWrapper(gym.make("Hopper-v4"), model)
    with pytest.raises(TypeError, match="Box action space"):
        HypothesisObservationWrapper(gym.make("MountainCar-v0"), model)


def test_pickled_wrapper_drops_the_model_until_set_model(model):
    env = HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model)
    env.reset(seed=0)
    env.step(np.array([1.0], np.float32))
    copy = pickle.loads(pickle.dumps(env))
    assert copy.model is None
    np.testing.assert_array_equal(copy.hypothesis.numpy(), env.hypothesis.numpy())
    with pytest.raises(RuntimeError, match="set_model"):
        copy.step(np.array([1.0], np.float32))
    copy.set_model(model)
    # the copy goes on from the pickled h' and env state, through the model it is given: as the original does
    for a in (1.0, -2.5):
        np.testing.assert_array_equal(copy.step(np.array([a], np.float32))[0], env.step(np.array([a], np.float32))[0])


def test_check_env_on_the_wrappers_other_modes(model):
    # ALH-g's h' (adaptive=False) and h' carried over resets (--authors-rollout's evaluation)
    check_env_strict(HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model, adaptive=False),
                     allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS)
    # carried over, h' after a seeded reset is the last episode's, so the same seed and action give another
    # observation: the quirk fails check_env's determinism check by design (the wrapper's docstring says so)
    with pytest.raises(AssertionError, match="Deterministic step observations are not equivalent"):
        check_env_strict(HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model, reset_hypothesis=False),
                         allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS)
