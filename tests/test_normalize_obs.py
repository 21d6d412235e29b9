"""--normalize-obs in the three online scripts: statistics of the warm-up's states, fixed when training starts, held
by checkpoints and model files; raw states before, standardised after; the hypothesis model's input maps."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import envs  # noqa: F401  (registers MultiNormEnv-v0)
from cleanrl_alh.plumbing.obs_maps import Inputs, ObsNormalization, hypothesis_input, obs_map
from tests.conftest import UNAVOIDABLE_CHECK_ENV_WARNINGS, check_env_strict, read_eval_csv, run_dir_of

TINY = dict(env_id="Hopper-v4", total_timesteps=300, learning_starts=150, batch_size=32, buffer_size=1000,
            hidden_dim=32, hypothesis_hidden_dim=16, eval_frequency=100, eval_episodes=1, log_frequency=50,
            progress=False, cuda=False, torch_threads=1, normalize_obs=True, adaptive=True)


def tiny_args(script, folder, **overrides):
    return script.Args(**{**TINY, "runs_dir": str(folder), **overrides})


def checkpoint_rows(folder):
    ckpt = torch.load(run_dir_of(folder) / "checkpoint.pt", weights_only=False)
    return ckpt, ckpt["replay_buffer"]["data"]


def test_statistics_are_the_warm_up_states_and_the_buffer_is_standardised_when_training_starts(script, tmp_path):
    # the warm-up alone, checkpointed at its last step: the buffer still holds raw states
    script.main(tiny_args(script, tmp_path / "warmup", total_timesteps=150, checkpoint_frequency=150))
    _, warmup = checkpoint_rows(tmp_path / "warmup")
    raw = warmup["obs"].double().numpy()
    # the whole run, checkpointed at its end
    script.main(tiny_args(script, tmp_path / "full", checkpoint_frequency=300, save_model=True))
    ckpt, rows = checkpoint_rows(tmp_path / "full")
    stats = ckpt["obs_normalization"]
    assert stats["fitted"] and len(warmup["obs"]) == 150
    np.testing.assert_array_equal(stats["mean"].numpy(), raw.mean(axis=0).astype(np.float32))
    np.testing.assert_array_equal(stats["std"].numpy(), raw.std(axis=0).astype(np.float32))
    # the warm-up's rows, standardised in place (obs and next_obs); every later row arrived standardised
    for name in ("obs", "next_obs"):
        torch.testing.assert_close(rows[name][:150], (warmup[name] - stats["mean"]) / stats["std"], rtol=0, atol=0)
    # within an episode each row's obs is the row before's next_obs: across the seam between the warm-up's rows
    # (standardised in place) and the first trained step's, and on to the run's end
    dones = rows["dones"].flatten()
    assert dones[149] == 0 and len(rows["obs"]) == 300
    for i in range(149, 299):
        if dones[i] == 0:
            assert torch.equal(rows["obs"][i + 1], rows["next_obs"][i]), i
    model_file = next(run_dir_of(tmp_path / "full").glob("*.cleanrl_model"))
    saved = torch.load(model_file, weights_only=True)
    assert torch.equal(saved["obs_normalization"]["mean"], stats["mean"])
    record = json.loads((run_dir_of(tmp_path / "full") / "obs_normalization.json").read_text())
    assert record["mean"] == stats["mean"].tolist() and record["step"] == 150 and record["constant_dims"] == []


def test_evaluation_before_training_sees_raw_states(script, tmp_path):
    normalised = script.main(tiny_args(script, tmp_path / "n", save_model=False))
    plain = script.main(tiny_args(script, tmp_path / "p", normalize_obs=False, save_model=False))
    assert normalised[0] == plain[0]  # step 100, before training: the same untrained actor on the same raw states
    assert normalised[-1] != plain[-1]


@pytest.mark.parametrize("stop", [100, 250])  # a checkpoint before the statistics are fixed, and one after
def test_a_resumed_run_gives_the_uninterrupted_runs_evaluations(script, tmp_path, stop):
    script.main(tiny_args(script, tmp_path / "full", save_model=False))
    script.main(tiny_args(script, tmp_path / "half", total_timesteps=stop, checkpoint_frequency=stop, save_model=False))
    half = run_dir_of(tmp_path / "half")
    script.main(tiny_args(script, tmp_path / "half", save_model=False, resume=str(half / "checkpoint.pt")))
    assert read_eval_csv(half) == read_eval_csv(run_dir_of(tmp_path / "full"))


def test_a_model_file_evaluates_with_the_runs_statistics(script, tmp_path):
    script.main(tiny_args(script, tmp_path, save_model=True))
    run = run_dir_of(tmp_path)
    path = next(run.glob("*.cleanrl_model"))
    from_file = script.evaluate_model(script.Args(evaluate_model=str(path), eval_episodes=2, cuda=False))
    # the same actor and model evaluated by hand, with the statistics the run folder recorded
    saved = torch.load(path, weights_only=True)
    args = tiny_args(script, tmp_path, eval_episodes=2)
    space = gym.make("Hopper-v4").observation_space
    actor, model = built(script, args, saved)
    record = json.loads((run / "obs_normalization.json").read_text())
    norm = obs_map(space, args.scale_bounded_obs, True)
    norm.fit(np.array([record["mean"]]))  # fitted, then set to the recorded statistics
    norm.centre[:], norm.half_range[:] = record["mean"], record["std"]
    m_input = hypothesis_input(space, args.scale_bounded_obs, "same", norm)
    by_hand = script.evaluate(actor, model, args, args.seed + 200_000, Inputs({}, None, norm, m_input))[0]
    raw = script.evaluate(actor, model, args, args.seed + 200_000, Inputs({}, None, None, None))[0]
    assert from_file == by_hand and from_file != raw


def built(script, args, saved):
    from alh_wrappers import HypothesisModel

    env = gym.make("Hopper-v4")
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    actor = script.Actor(obs_dim, env.action_space, args.hypothesis_dim, args.hidden_dim)
    actor.load_state_dict(saved["actor"])
    model = HypothesisModel(obs_dim, act_dim, hypothesis_dim=args.hypothesis_dim, hidden_dim=args.hypothesis_hidden_dim)
    model.load_state_dict(saved["hypothesis_model"])
    return actor, model


@pytest.mark.parametrize("choice", ["same", "raw"])
def test_the_adaptive_h_adapts_on_the_states_m_reads(td3, choice):
    from alh_wrappers import HypothesisModel

    space = gym.make("Hopper-v4").observation_space
    norm = obs_map(space, False, True)
    norm.fit(np.random.default_rng(0).normal(3.0, 2.0, (50, space.shape[0])))
    model = HypothesisModel(space.shape[0], 3, hidden_dim=16)
    inputs = Inputs({}, None, norm, hypothesis_input(space, False, choice, norm))
    env = td3.make_env("Hopper-v4", 0, 0, False, "", inputs, model, adaptive=True)()
    obs, _ = env.reset(seed=0)
    s, _ = env.split(obs)
    action = np.full(3, 0.5, np.float32)
    obs, reward, *_ = env.step(action)
    read = s if choice == "same" else norm.raw(s)  # standardised, or the env's raw state
    x = np.concatenate([read, action, [reward]]).astype(np.float32)
    expected = model.incremental(model.h0.detach(), torch.as_tensor(x))
    torch.testing.assert_close(torch.as_tensor(env.split(obs)[1]), expected)
    np.testing.assert_allclose(norm(norm.raw(s)), s, atol=1e-5)  # s itself is standardised


def test_with_scale_bounded_obs_the_statistics_are_those_of_the_scaled_states(td3, tmp_path):
    td3.main(tiny_args(td3, tmp_path, env_id="MultiNormEnv-v0", scale_bounded_obs=True, save_model=True,
                       hypothesis_input_scale="raw"))
    record = json.loads((run_dir_of(tmp_path) / "obs_normalization.json").read_text())
    assert -1 <= record["mean"][0] <= 1 and 0 < record["std"][0] <= 1  # of (s - 300) / 300, not of s in [0, 600]


def test_a_dimension_that_did_not_vary_is_centred_and_said():
    norm = ObsNormalization(gym.spaces.Box(-np.inf, np.inf, (2,)))
    assert norm.fit(np.array([[0.0, 7.0], [2.0, 7.0]])) == [1]
    assert norm.half_range.tolist() == [1.0, 1.0] and norm.centre.tolist() == [1.0, 7.0]
    assert norm(np.array([3.0, 8.0])).tolist() == [2.0, 1.0]


def test_the_standardised_env_alone_and_under_the_hypothesis_wrapper_passes_check_env():
    from alh_wrappers import HypothesisModel, HypothesisObservationWrapper

    for env_id, scale_bounded in (("Hopper-v4", False), ("MultiNormEnv-v0", True)):
        space = gym.make(env_id).observation_space
        norm = obs_map(space, scale_bounded, True)
        for fitted in (False, True):
            if fitted:
                space.seed(0)
                raw = np.array([space.sample() for _ in range(50)])  # Hopper's unbounded space samples N(0, 1)
                norm.fit(raw if norm.inner is None else norm.inner(raw))
            env = norm.wrap(gym.make(env_id))
            check_env_strict(env, allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS, skip_render_check=True)
            model = HypothesisModel.for_env(env, hidden_dim=16)
            for adaptive in (False, True):
                wrapped = HypothesisObservationWrapper(env, model, adaptive=adaptive,
                                                       hypothesis_input=hypothesis_input(space, scale_bounded, "raw",
                                                                                         norm))
                check_env_strict(wrapped, allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS, skip_render_check=True)
