"""What the online scripts (TD3, DDPG, SAC) must hold alike: every numeric flag checked up front, the
actor and critic width flag, one clean TensorBoard curve after a resume, model files that load with
weights_only=True, the authors' rollout quirks behind --authors-rollout, and the bias scheme's training starts,
zero warm-up and time limits."""

import importlib
import math
import subprocess
import sys
import types
from dataclasses import fields

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from alh_wrappers import HypothesisModel
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.obs_maps import BoundedObsScaling, Inputs
from tests.conftest import ROOT, episode_states, run_dir_of, scalars

TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, eval_frequency=100, eval_episodes=2, log_frequency=50, progress=False,
            save_model=True, cuda=False, torch_threads=1)

def tiny_args(script, tmp_path, **overrides):
    return script.Args(**{**TINY, "runs_dir": str(tmp_path), **overrides})


def numeric_fields(args_class):
    """(name, is_float) of every int or float field, optional ones included."""
    out = []
    for f in fields(args_class):
        kinds = set(f.type.__args__) if isinstance(f.type, types.UnionType) else {f.type}
        if kinds & {int, float}:
            out.append((f.name, float in kinds))
    return out


def test_every_numeric_flag_refuses_a_bad_value_in_one_sentence(script, tmp_path):
    walked = numeric_fields(script.Args)
    assert len(walked) >= 20  # the walk sees the fields (a type-annotation change would empty it)
    for name, is_float in walked:
        for bad in ([-1.0, math.nan] if is_float else [-1]):
            args = tiny_args(script, tmp_path, **{name: bad})
            with pytest.raises(ConfigError) as error:
                script.check_args(args)
            message = str(error.value)
            assert "\n" not in message and f"--{name.replace('_', '-')}" in message, (name, bad, message)


@pytest.mark.parametrize("flag", ["--sigma", "--hypothesis-noise-scale"])
def test_negative_weak_model_settings_are_one_line_from_the_command_line(flag):
    result = subprocess.run([sys.executable, str(ROOT / "cleanrl_alh" / "td3_alh.py"), flag, "-1",
                             "--total-timesteps", "10"], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"td3_alh.py: error: {flag} must be")


def test_hidden_dim_sets_the_width_of_every_actor_and_critic_layer(script, tmp_path):
    args = tiny_args(script, tmp_path, hidden_dim=24, checkpoint_frequency=200)
    script.main(args)
    run = run_dir_of(tmp_path)
    saved = torch.load(next(run.glob("*.cleanrl_model")), weights_only=True)
    assert saved["args"]["hidden_dim"] == 24
    checkpoint = torch.load(run / "checkpoint.pt", weights_only=False)
    for networks in (saved, checkpoint):  # the model file and the checkpoint that a resume reads
        critics = [k for k in ("qf1", "qf2", "qf1_target", "qf2_target") if k in networks]
        actors = [k for k in ("actor", "target_actor") if k in networks]  # SAC has no target actor
        assert len(critics) >= 2 and actors
        for net in [*actors, *critics]:
            weights = {k: v.shape for k, v in networks[net].items() if k.endswith("weight")}
            assert weights["fc1.weight"][0] == 24 and weights["fc2.weight"] == (24, 24), net
            # the actor's output heads: TD3's and DDPG's fc_mu, SAC's fc_mean and fc_logstd
            heads = [k for k in weights if k.startswith("fc_")] if "actor" in net else ["fc3.weight"]
            assert heads and all(weights[k][1] == 24 for k in heads), net
    # --evaluate-model rebuilds the networks at the saved width (a 256-wide actor would not load)
    returns = script.evaluate_model(script.Args(evaluate_model=str(next(run.glob("*.cleanrl_model"))),
                                                     eval_episodes=1, cuda=False))
    assert len(returns) == 1
    # and a resume must pass the same width: it is an algorithm flag
    with pytest.raises(ConfigError, match="--hidden-dim"):
        script.main(tiny_args(script, tmp_path, resume=str(run / "checkpoint.pt")))


def steps_of(run_dir, tag):
    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return [e.step for e in acc.Scalars(tag)]


def test_a_resumed_run_leaves_one_clean_tensorboard_curve(script, tmp_path):
    # an interrupted run: it got to step 300, but its last checkpoint is from step 200
    script.main(tiny_args(script, tmp_path, checkpoint_frequency=200))
    run = run_dir_of(tmp_path)
    before = steps_of(run, "losses/qf1_loss")
    script.main(tiny_args(script, tmp_path, checkpoint_frequency=200, resume=str(run / "checkpoint.pt")))
    assert len(list(run.glob("events.out.tfevents.*"))) == 2
    for tag in ["losses/qf1_loss", "eval/episodic_return", "charts/SPS"]:
        steps = steps_of(run, tag)
        assert len(steps) == len(set(steps)), (tag, steps)
        assert steps == sorted(steps)
    assert steps_of(run, "losses/qf1_loss") == before  # the same steps, each once


def test_saved_model_holds_only_tensors_and_plain_containers(script, tmp_path):
    script.main(tiny_args(script, tmp_path, adaptive=True, checkpoint_frequency=300))
    run = run_dir_of(tmp_path)
    saved = torch.load(next(run.glob("*.cleanrl_model")), weights_only=True)
    assert isinstance(saved["last_eval_h"], torch.Tensor)
    # the training checkpoint holds pickled envs and RNG states: the safe loader refuses it ...
    with pytest.raises(Exception, match="Weights only load failed"):
        torch.load(run / "checkpoint.pt", weights_only=True)
    # ... and so does --evaluate-model, with a sentence that says what to pass instead
    with pytest.raises(ConfigError, match="holds pickled objects .* --save-model.* --resume"):
        script.evaluate_model(script.Args(evaluate_model=str(run / "checkpoint.pt"), cuda=False))


# ---------------------------------------------------------------------------------------------
# --authors-rollout


def hand_built_evaluation(script, actor, model, args, eval_seed, carry_over):
    """Evaluation written out step by step: h' = h_0 at the start (of every episode, or of the first
    one only when ``carry_over``), then h' = normalize(h' + M({(s, a, r)})) after each step."""
    env = gym.make(args.env_id)
    h, returns = None, []
    for episode in range(args.eval_episodes):
        s, _ = env.reset(seed=eval_seed + episode)
        if h is None or not carry_over:
            h = model.h0.detach().clone()
        done, total = False, 0.0
        while not done:
            with torch.no_grad():  # SAC evaluates with the tanh of its policy's mean
                act = getattr(actor, "deterministic_action", actor)
                a = act(torch.as_tensor(s, dtype=torch.float32)[None], h[None])[0].numpy()
            a = a.clip(env.action_space.low, env.action_space.high)
            s_next, r, terminated, truncated, _ = env.step(a)
            x = torch.as_tensor(np.concatenate([s, a, [r]]), dtype=torch.float32)
            with torch.no_grad():
                h = model.incremental(h, x)
            total += float(r)
            s, done = s_next, terminated or truncated
        returns.append(total)
    return returns, h.numpy()


def trained_parts(script, tmp_path):
    """A hypothesis model whose h_0 has moved and an actor, from a tiny run."""
    script.main(tiny_args(script, tmp_path, adaptive=True))
    saved = torch.load(next(run_dir_of(tmp_path).glob("*.cleanrl_model")), weights_only=True)
    env = gym.make("MultiNormEnv-v0")
    actor = script.Actor(1, env.action_space, 64)
    actor.load_state_dict(saved["actor"])
    model = HypothesisModel(1, 1, hidden_dim=16)
    model.load_state_dict(saved["hypothesis_model"])
    return actor, model


@pytest.mark.parametrize("authors_rollout", [False, True])
def test_evaluation_resets_h_per_episode_or_once_per_evaluation(script, tmp_path, authors_rollout):
    actor, model = trained_parts(script, tmp_path)
    args = tiny_args(script, tmp_path, eval_episodes=3, authors_rollout=authors_rollout)
    raw = Inputs({}, None, None, None)  # the env's own states, as hand_built_evaluation's
    returns, _, last_h = script.evaluate(actor, model, args, 1234, raw)
    expected, expected_h = hand_built_evaluation(script, actor, model, args, 1234, carry_over=authors_rollout)
    np.testing.assert_allclose(returns, expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(last_h, expected_h, rtol=1e-6, atol=1e-6)


def test_wrapper_carries_h_over_to_the_next_episode_only_when_asked():
    from alh_wrappers import HypothesisModel, HypothesisObservationWrapper

    model = HypothesisModel(1, 1, hidden_dim=16)
    with torch.no_grad():
        model.h0.fill_(0.5)
    for reset_hypothesis in (True, False):
        env = HypothesisObservationWrapper(gym.make("MultiNormEnv-v0"), model, reset_hypothesis=reset_hypothesis)
        obs, _ = env.reset(seed=0)
        np.testing.assert_array_equal(obs[1:], np.full(64, 0.5, np.float32))  # the first reset: h_0
        obs, *_ = env.step(np.array([1.0], np.float32))
        carried = obs[1:].copy()
        obs, _ = env.reset(seed=1)
        np.testing.assert_array_equal(obs[1:], np.full(64, 0.5, np.float32) if reset_hypothesis else carried)


# SAC samples its actions from the policy, so its collected actions do not pin h down: test_sac_alh.py checks
# the h that SAC collects with.
@pytest.mark.parametrize("name", ["td3_alh", "ddpg_alh"])
def test_authors_rollout_collects_alh_g_data_with_the_h_of_the_last_evaluation(name, tmp_path):
    script = importlib.import_module(f"cleanrl_alh.{name}")
    # The actor never trains (policy_frequency beyond the run) and there is no exploration noise, so every
    # collected action after the evaluation at step 200 is actor(s, h') with h' the one that evaluation left.
    args = tiny_args(script, tmp_path, total_timesteps=260, eval_frequency=200, checkpoint_frequency=260,
                     policy_frequency=10**6, exploration_noise=0.0, authors_rollout=True)
    script.main(args)
    ckpt = torch.load(run_dir_of(tmp_path) / "checkpoint.pt", weights_only=False)
    actor = script.Actor(1, gym.make("MultiNormEnv-v0").action_space, 64)
    actor.load_state_dict(ckpt["actor"])
    data = ckpt["replay_buffer"]["data"]
    s, a = data["obs"][200:260], data["actions"][200:260]
    stale = ckpt["last_eval_h"].expand(len(s), -1)
    with torch.no_grad():
        np.testing.assert_allclose(a, actor(s, stale).clamp(-6, 6), rtol=1e-6, atol=1e-6)
        h0 = torch.as_tensor(ckpt["hypothesis_model"]["h0"]).expand(len(s), -1)
        assert not torch.allclose(a, actor(s, h0).clamp(-6, 6), atol=1e-4)  # not the live h_0 (the default)


def test_bias_scheme_and_time_limits(script, tmp_path):
    """Bias scheme: zero warm-up actions from U(200, 260), so a training episode only ends by its time limit at
    step 100; evaluation from U(0, 600). The replay buffer holds the true final observation of that step
    (SAME_STEP autoreset), and done is set there only with --truncation-as-terminal."""
    for truncation_as_terminal in (False, True):
        folder = tmp_path / str(truncation_as_terminal)
        args = tiny_args(script, folder, bias_scheme=True, total_timesteps=150, learning_starts=150,
                         checkpoint_frequency=150, eval_frequency=150, eval_episodes=6, save_eval_states=True,
                         save_model=False, truncation_as_terminal=truncation_as_terminal)
        script.main(args)
        run = run_dir_of(folder)
        data = torch.load(run / "checkpoint.pt", weights_only=False)["replay_buffer"]["data"]
        assert len(data["obs"]) == 150 and torch.all(data["actions"] == 0)
        space = gym.make("MultiNormEnv-v0").observation_space
        raw = BoundedObsScaling(space).raw(data["obs"].numpy()) if args.scale_bounded_obs else data["obs"].numpy()
        assert np.all((raw >= 200) & (raw <= 260))
        assert torch.equal(data["next_obs"], data["obs"])  # s' = s + 0, also at the time limit (not the reset state)
        assert data["obs"][100] != data["obs"][99]  # a new episode started after step 100
        expected = torch.zeros(150)
        if truncation_as_terminal:
            expected[99] = 1
        assert torch.equal(data["dones"].flatten(), expected)
        assert scalars(run)["charts/episodic_length"] == [100.0]
        starts = [x[0, 0] for x in episode_states(np.load(run / "eval_states.npz")).values()]
        assert len(starts) == 6 and (min(starts) < 200 or max(starts) > 260)  # evaluation from U(0, 600)
