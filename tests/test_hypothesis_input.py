"""--hypothesis-input-scale, alike in td3_alh.py, ddpg_alh.py and sac_alh.py: the hypothesis model M reads raw or
scaled states whatever the actor and critics get (--scale-bounded-obs), in its weak-model updates, its localized
hypotheses and the adaptive wrapper's h'; the default, "same", is what the networks see."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401  (registers MultiNormEnv-v0)
from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.obs_maps import BoundedObsScaling, HypothesisInput, Inputs, hypothesis_input
from tests.conftest import UNAVOIDABLE_CHECK_ENV_WARNINGS, check_env_strict, run_dir_of

TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, hidden_dim=32, eval_frequency=150, eval_episodes=2, log_frequency=50,
            progress=False, cuda=False, torch_threads=1, adaptive=True)
MULTINORM = gym.spaces.Box(0.0, 600.0, (1,), np.float32)


def tiny_args(script, tmp_path, **overrides):
    return script.Args(**{**TINY, "runs_dir": str(tmp_path), **overrides})


def test_the_map_is_none_where_m_reads_what_the_networks_see_and_exact_where_it_scales():
    hopper = gym.make("Hopper-v4").observation_space
    for scaled in (True, False):
        assert hypothesis_input(MULTINORM, scaled, "same") is None
        assert hypothesis_input(hopper, scaled, "raw") is None and hypothesis_input(hopper, scaled, "scaled") is None
    assert hypothesis_input(MULTINORM, True, "scaled") is None and hypothesis_input(MULTINORM, False, "raw") is None
    to_scaled, to_raw = hypothesis_input(MULTINORM, False, "scaled"), hypothesis_input(MULTINORM, True, "raw")
    assert isinstance(to_scaled, HypothesisInput) and isinstance(to_raw, HypothesisInput)
    raw = np.array([[0.0], [150.0], [600.0], [431.25]], np.float32)
    scaling = BoundedObsScaling(MULTINORM)
    # raw networks, scaled M: exactly --scale-bounded-obs's states, from numpy and from torch alike
    np.testing.assert_array_equal(to_scaled(raw), [[-1.0], [-0.5], [1.0], [0.4375]])
    np.testing.assert_array_equal(to_scaled(torch.from_numpy(raw)).numpy(), scaling(raw))
    # scaled networks, raw M: the raw states back (these are exact; in general up to a float32 rounding)
    np.testing.assert_array_equal(to_raw(scaling(raw)), raw)
    np.testing.assert_array_equal(to_raw(torch.from_numpy(scaling(raw))).numpy(), raw)
    grid = np.linspace(0, 600, 60001, dtype=np.float32).reshape(-1, 1)
    np.testing.assert_allclose(to_raw(torch.from_numpy(scaling(grid))).numpy(), grid, rtol=0, atol=3.1e-5)


def test_the_wrapper_feeds_m_the_mapped_state_and_passes_check_env():
    env = gym.make("MultiNormEnv-v0")
    model = HypothesisModel.for_env(env, hidden_dim=16)
    to_scaled = hypothesis_input(env.observation_space, False, "scaled")
    wrapped = HypothesisObservationWrapper(env, model, adaptive=True, hypothesis_input=to_scaled)
    check_env_strict(wrapped, allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS, skip_render_check=True)
    obs, _ = wrapped.reset(seed=4)
    action = np.array([2.5], np.float32)
    next_obs, reward, *_ = wrapped.step(action)
    assert next_obs[0] == np.float32(obs[0] + 2.5)  # the observation itself stays the env's
    x = torch.tensor([(obs[0] - 300.0) / 300.0, 2.5, reward], dtype=torch.float32)
    expected = model.incremental(model.h0.detach(), x)
    np.testing.assert_array_equal(next_obs[1:], expected.detach().numpy())


def recorded_states(script, monkeypatch):
    """The smallest and largest s that reach the actor, M on replay batches (weak-model updates, localization) and
    M on the wrapper's single tuples, during a run."""
    seen = {k: [np.inf, -np.inf] for k in ("actor", "m_batch", "m_rollout")}
    actor_forward, encode = script.Actor.forward, HypothesisModel._encode

    def note(key, s):
        seen[key] = [min(seen[key][0], float(s.min())), max(seen[key][1], float(s.max()))]

    def actor_spy(self, x, h=None):
        note("actor", x[..., :1])
        return actor_forward(self, x, h)

    def encode_spy(self, x):
        note("m_batch" if x.dim() > 1 else "m_rollout", x[..., :1])
        return encode(self, x)

    monkeypatch.setattr(script.Actor, "forward", actor_spy)
    monkeypatch.setattr(HypothesisModel, "_encode", encode_spy)
    return seen


def in_scale(low_high, scaled: bool) -> bool:
    """Whether states seen in [low, high] are scaled ones (in [-1, 1]) or raw ones (in [0, 600], in the hundreds)."""
    low, high = low_high
    return -1.0 <= low and high <= 1.0 if scaled else 0.0 <= low and high <= 600.0 and high > 10.0


@pytest.mark.parametrize("networks_scaled, choice, m_scaled",
                         [(False, "same", False), (True, "same", True), (True, "raw", False), (False, "scaled", True),
                          (True, "scaled", True), (False, "raw", False)])
def test_networks_and_m_each_get_the_states_they_should(script, tmp_path, monkeypatch, networks_scaled, choice,
                                                        m_scaled):
    seen = recorded_states(script, monkeypatch)
    script.main(tiny_args(script, tmp_path, scale_bounded_obs=networks_scaled, hypothesis_input_scale=choice,
                          checkpoint_frequency=300))
    ckpt = torch.load(run_dir_of(tmp_path) / "checkpoint.pt", weights_only=False)
    stored = ckpt["replay_buffer"]["data"]["obs"]
    assert in_scale((float(stored.min()), float(stored.max())), networks_scaled)  # the buffer holds the networks'
    assert in_scale(seen["actor"], networks_scaled)
    assert in_scale(seen["m_batch"], m_scaled) and in_scale(seen["m_rollout"], m_scaled)


def test_a_choice_that_names_what_the_networks_see_changes_no_number(script, tmp_path):
    for scaled, choice in ((False, "raw"), (True, "scaled")):
        default = script.main(tiny_args(script, tmp_path / f"{scaled}-same", scale_bounded_obs=scaled))
        named = script.main(tiny_args(script, tmp_path / f"{scaled}-{choice}", scale_bounded_obs=scaled,
                                      hypothesis_input_scale=choice))
        assert named == default


def test_checkpoints_resume_with_the_choice_and_refuse_another(script, tmp_path):
    common = dict(scale_bounded_obs=True, hypothesis_input_scale="raw", eval_frequency=100)
    whole = script.main(tiny_args(script, tmp_path / "whole", **common))
    script.main(tiny_args(script, tmp_path / "part", **common, total_timesteps=200, checkpoint_frequency=200))
    checkpoint = str(run_dir_of(tmp_path / "part") / "checkpoint.pt")
    with pytest.raises(ConfigError, match=r"--hypothesis-input-scale same differs from the checkpoint's "
                                          r"\(--hypothesis-input-scale raw\)"):
        script.main(tiny_args(script, tmp_path / "part", **{**common, "hypothesis_input_scale": "same"},
                              resume=checkpoint))
    assert script.main(tiny_args(script, tmp_path / "part", **common, resume=checkpoint)) == whole


def test_a_model_file_is_evaluated_with_the_states_its_m_read(script, tmp_path):
    script.main(tiny_args(script, tmp_path, scale_bounded_obs=True, hypothesis_input_scale="raw", save_model=True))
    model_file = str(next(run_dir_of(tmp_path).glob("*.cleanrl_model")))
    returns = script.evaluate_model(script.Args(evaluate_model=model_file, eval_episodes=3, cuda=False))
    saved = torch.load(model_file, weights_only=True)
    assert saved["args"]["hypothesis_input_scale"] == "raw"
    env = gym.make("MultiNormEnv-v0")
    actor = script.Actor(1, env.action_space, 64, TINY["hidden_dim"])
    actor.load_state_dict(saved["actor"])
    model = HypothesisModel(1, 1, hidden_dim=16)
    model.load_state_dict(saved["hypothesis_model"])
    run_args = script.Args(**{**saved["args"], "eval_episodes": 3})
    scaling = BoundedObsScaling(env.observation_space)
    m_raw = hypothesis_input(env.observation_space, True, "raw")
    direct = script.evaluate(actor, model, run_args, 1 + 200_000, Inputs({}, None, scaling, m_raw))[0]
    m_scaled = script.evaluate(actor, model, run_args, 1 + 200_000, Inputs({}, None, scaling, None))[0]
    assert returns == direct and returns != m_scaled


def test_the_choice_is_refused_beside_no_hypothesis(script, tmp_path):
    with pytest.raises(ConfigError, match="--hypothesis-input-scale only applies to an agent with hypotheses"):
        script.main(tiny_args(script, tmp_path, hypothesis=False, adaptive=False, hypothesis_input_scale="raw"))
