import ast
import importlib.util
import math
import re
from dataclasses import fields, replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch.distributions import Normal

from alh_wrappers import HypothesisModel
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.eval_outputs import multinorm_value_curve
from cleanrl_alh.plumbing.evaluation import value_reader
from cleanrl_alh.plumbing.obs_maps import BoundedObsScaling, run_inputs
from tests.conftest import (
    ROOT,
    CommandLine,
    NaNRewardEnv,
    adam_steps,
    field_docstrings,
    read_eval_csv,
    run_dir_of,
    scalars,
    spy_on_plugin,
)

SCRIPT = ROOT / "cleanrl_alh" / "sac_alh.py"
TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, hidden_dim=64, eval_frequency=150, eval_episodes=1, log_frequency=50,
            progress=False, save_model=True, cuda=False, torch_threads=1)
# With TINY: updates at steps 100..299; every policy_frequency = 2 steps a delayed update of 2 actor (and alpha)
# steps; the weak model's every delta_mem = 10 steps.
CRITIC_UPDATES, ACTOR_STEPS, WEAK_MODEL_UPDATES = 200, 200, 20
TD3_ONLY = {"learning_rate", "policy_noise", "exploration_noise", "noise_clip", "stand_in_hypothesis"}
SAC_ONLY = {"policy_lr", "q_lr", "target_network_frequency", "alpha", "autotune"}


@pytest.fixture(scope="module")
def sac():
    return importlib.import_module("cleanrl_alh.sac_alh")


def tiny_args(sac, tmp_path, **overrides):
    return sac.Args(**{**TINY, "runs_dir": str(tmp_path), **overrides})


# ---------------------------------------------------------------------------------------------
# The script alone, its Args and networks


def test_script_is_standalone():
    """Copied alone into another project with this distribution installed, sac_alh.py may import only the
    plug-in (alh_wrappers) and the shared run plumbing (cleanrl_alh.plumbing), which imports the project's envs package
    only for MultiNormEnv-v0, so that the copy runs beside a project's own envs package."""
    tree = ast.parse(SCRIPT.read_text())
    modules = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    modules |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    ours = {m for m in modules if m.split(".")[0] in {"alh_wrappers", "envs", "cleanrl_alh", "td3_alh", "tests"}}
    assert {m for m in ours if not m.startswith("cleanrl_alh.plumbing.")} == {"alh_wrappers"}


def test_args_are_cleanrl_sac_defaults(sac):
    args = sac.Args()
    assert (args.env_id, args.total_timesteps, args.buffer_size, args.gamma, args.tau, args.batch_size,
            args.learning_starts, args.policy_lr, args.q_lr, args.policy_frequency, args.target_network_frequency,
            args.alpha, args.autotune, args.hidden_dim) == (
        "Hopper-v4", 1000000, 1000000, 0.99, 0.005, 256, 5000, 3e-4, 1e-3, 2, 1, 0.2, True, 256)
    assert (sac.LOG_STD_MIN, sac.LOG_STD_MAX) == (-5, 2)
    assert args.exp_name == "sac_alh"


def test_args_share_every_alh_and_run_flag_of_td3_alh(sac, td3):
    """SAC and TD3 differ in the algorithm only: every other flag has the same name and default."""
    td3_fields = {f.name: f.default for f in fields(td3.Args) if f.name not in TD3_ONLY}
    sac_fields = {f.name: f.default for f in fields(sac.Args) if f.name not in SAC_ONLY}
    assert sac_fields.pop("exp_name") == "sac_alh" and td3_fields.pop("exp_name") == "td3_alh"
    assert sac_fields.pop("learning_starts") == 5000 and td3_fields.pop("learning_starts") == 25000
    # SAC scales bounded observations by default (its log-std head needs it), TD3 keeps the authors' raw states
    assert sac_fields.pop("scale_bounded_obs") is True and td3_fields.pop("scale_bounded_obs") is False
    assert sac_fields == td3_fields
    assert SAC_ONLY <= {f.name for f in fields(sac.Args)}


def test_networks_of_cleanrl_shape_take_the_hypothesis(sac):
    qf = sac.SoftQNetwork(11, 3, 64)
    assert [(m.in_features, m.out_features) for m in (qf.fc1, qf.fc2, qf.fc3)] == [(78, 256), (256, 256), (256, 1)]
    env = gym.make("MultiNormEnv-v0")
    actor = sac.Actor(1, env.action_space, 64, hidden_dim=32)
    assert [(m.in_features, m.out_features) for m in (actor.fc1, actor.fc2, actor.fc_mean, actor.fc_logstd)] == [
        (65, 32), (32, 32), (32, 1), (32, 1)]
    assert actor.action_scale.tolist() == [6.0] and actor.action_bias.tolist() == [0.0]
    with torch.no_grad():
        actor.fc_logstd.bias.fill_(100.0)  # the log-std saturates at its bounds, squashed by tanh
        _, log_std = actor(torch.zeros(3, 1), torch.zeros(3, 64))
        assert torch.allclose(log_std, torch.full((3, 1), 2.0))
        actor.fc_logstd.bias.fill_(-100.0)
        _, log_std = actor(torch.zeros(3, 1), torch.zeros(3, 64))
        assert torch.allclose(log_std, torch.full((3, 1), -5.0))


def test_a_fresh_actor_on_raw_multinorm_states_saturates_its_log_std_and_on_scaled_ones_does_not(sac):
    """Why sac_alh.py scales bounded observations by default (tests/test_obs_scaling.py tests the map): a fresh
    actor seeing raw MultiNormEnv states has its tanh-bounded log-std pinned at a bound for most states (seed 3:
    -5 from s = 50 on, where the autotuned alpha then grows without bound); scaled, it is not."""
    env = gym.make("MultiNormEnv-v0")
    s = np.linspace(0.0, 600.0, 13, dtype=np.float32).reshape(-1, 1)
    scaled = BoundedObsScaling(env.observation_space)(s)
    torch.manual_seed(3)
    _, raw_log_std = sac.Actor(1, env.action_space, hidden_dim=64)(torch.from_numpy(s))
    torch.manual_seed(3)
    _, scaled_log_std = sac.Actor(1, env.action_space, hidden_dim=64)(torch.from_numpy(scaled))
    assert (raw_log_std < -4.99).float().mean() > 0.8
    assert (scaled_log_std.abs() < 4.0).all()


def squashed_gaussian(actor, x, h):
    """What Actor.get_action must compute, written with torch.distributions: one standard normal draw per
    action entry, a = tanh(u) * scale + bias,
    log pi(a) = sum over entries of Normal.log_prob(u) - log(scale (1 - tanh(u)^2) + 1e-6)."""
    mean, log_std = actor(x, h)
    normal = Normal(mean, log_std.exp())
    u = mean + log_std.exp() * torch.randn(mean.shape)
    y = torch.tanh(u)
    log_prob = (normal.log_prob(u) - torch.log(actor.action_scale * (1 - y.pow(2)) + 1e-6)).sum(1, keepdim=True)
    return y * actor.action_scale + actor.action_bias, log_prob


@pytest.fixture
def tiny_agent(sac):
    """Networks and a batch of 5 on an asymmetric 2-D action space (scale 3, bias 1: the correction sees the
    scale), with hypotheses of size 4."""
    torch.manual_seed(0)
    space = gym.spaces.Box(-2.0, 4.0, (2,), np.float32)
    actor = sac.Actor(3, space, hypothesis_dim=4, hidden_dim=8)
    qf1, qf2 = sac.SoftQNetwork(3, 2, 4, 8), sac.SoftQNetwork(3, 2, 4, 8)
    data = {"obs": torch.randn(5, 3), "next_obs": torch.randn(5, 3), "actions": torch.rand(5, 2) * 6 - 2,
            "rewards": torch.randn(5, 1), "dones": torch.tensor([[0.0], [1.0], [0.0], [0.0], [1.0]])}
    return actor, qf1, qf2, data, torch.randn(5, 4)


def test_tanh_gaussian_sample_and_log_prob_match_torch_distributions(tiny_agent):
    actor, _, _, data, h = tiny_agent
    torch.manual_seed(7)
    action, log_prob = actor.get_action(data["obs"], h)
    torch.manual_seed(7)
    expected_action, expected_log_prob = squashed_gaussian(actor, data["obs"], h)
    torch.testing.assert_close(action, expected_action)
    torch.testing.assert_close(log_prob, expected_log_prob)
    assert log_prob.shape == (5, 1) and ((action >= -2) & (action <= 4)).all()
    mean, _ = actor(data["obs"], h)
    torch.testing.assert_close(actor.deterministic_action(data["obs"], h), torch.tanh(mean) * 3 + 1)


# ---------------------------------------------------------------------------------------------
# Smoke runs

VARIANTS = {
    "ALH-g": {},
    "ALH-a": {"adaptive": True},
    "no-detach": {"detach": False},
    "no-localization": {"localization": False},
    "no-adaptation": {"adaptation": False},
    "plain-SAC": {"hypothesis": False},
    "bias-scheme": {"bias_scheme": True, "adaptive": True},
    "truncation-as-terminal": {"truncation_as_terminal": True},
    "fixed-alpha": {"autotune": False, "alpha": 0.1},
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_smoke_run_on_multinorm(sac, tmp_path, monkeypatch, variant):
    made, localized = spy_on_plugin(sac, monkeypatch)
    args = tiny_args(sac, tmp_path, checkpoint_frequency=TINY["total_timesteps"], **VARIANTS[variant])
    rows = sac.main(args)
    run = run_dir_of(tmp_path)

    # evaluation: eval.csv has a row per evaluation
    assert [r["step"] for r in rows] == [150, 300]
    csv_lines = read_eval_csv(run).splitlines()
    assert csv_lines[0] == "step,mean,std,return_0" and [line.split(",")[0] for line in csv_lines[1:]] == ["150", "300"]

    # logging: CleanRL SAC's tags
    tags = scalars(run)
    for tag in ["losses/qf1_values", "losses/qf2_values", "losses/qf1_loss", "losses/qf2_loss", "losses/qf_loss",
                "losses/actor_loss", "losses/alpha", "charts/SPS", "charts/episodic_return",
                "charts/episodic_length", "eval/episodic_return", "eval/episodic_return_std"]:
        assert tag in tags, tag
    assert len(tags["losses/qf1_loss"]) == CRITIC_UPDATES // TINY["log_frequency"]
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    saved = torch.load(run / "sac_alh.cleanrl_model", weights_only=True)
    if args.autotune:
        assert "losses/alpha_loss" in tags and tags["losses/alpha"][-1] != 1.0  # alpha = exp(log_alpha) moved
        assert adam_steps(ckpt["a_optimizer"]) == {ACTOR_STEPS}
        assert math.isclose(tags["losses/alpha"][-1], saved["log_alpha"].exp().item(), rel_tol=1e-6)
    else:
        assert "losses/alpha_loss" not in tags and tags["losses/alpha"] == pytest.approx([0.1] * 4)
        assert "a_optimizer" not in ckpt and "log_alpha" not in saved

    # gradient updates: one critic step per update, policy_frequency actor steps per delayed update; the target
    # critics trail the online ones
    assert ckpt["script"] == "sac_alh" and ckpt["step"] == TINY["total_timesteps"]
    assert adam_steps(ckpt["q_optimizer"]) == {CRITIC_UPDATES}
    assert adam_steps(ckpt["actor_optimizer"]) == {ACTOR_STEPS}
    for net in ["qf1", "qf2"]:
        assert not torch.equal(ckpt[net]["fc1.weight"], ckpt[f"{net}_target"]["fc1.weight"]), net

    # --save-model: the file loads into the script's networks
    assert {"actor", "qf1", "qf2", "qf1_target", "qf2_target"} <= set(saved) and "target_actor" not in saved
    h_dim = args.hypothesis_dim if args.hypothesis else 0
    env = gym.make(args.env_id)
    sac.Actor(1, env.action_space, h_dim, args.hidden_dim).load_state_dict(saved["actor"])
    sac.SoftQNetwork(1, 1, h_dim, args.hidden_dim).load_state_dict(saved["qf2"])
    assert saved["args"]["scale_bounded_obs"]  # MultiNormEnv's [0, 600] reached them on [-1, 1]

    n_critic_params = len(ckpt["q_optimizer"]["param_groups"][0]["params"])
    n_actor_params = len(ckpt["actor_optimizer"]["param_groups"][0]["params"])
    if not args.hypothesis:
        assert "hypothesis_model" not in saved and not any(t.startswith("hypothesis/") for t in tags)
        assert [with_model for with_model, _ in made] == [False] * 3 and localized == []
        assert (n_critic_params, n_actor_params) == (12, 8)
        return

    # the weak model was updated every delta_mem updates; h_0 left zero
    for tag in ["hypothesis/weak_model_loss", "hypothesis/distance_h1", "hypothesis/distance_h2",
                "hypothesis/diversity", "hypothesis/h0_distance", "hypothesis/h0_norm"]:
        assert tag in tags, tag
    assert tags["hypothesis/h0_norm"][-1] > 0
    assert adam_steps(ckpt["hypothesis_optimizers"]["optimizer"]) == {WEAK_MODEL_UPDATES}
    assert adam_steps(ckpt["hypothesis_optimizers"]["h0_optimizer"]) == {WEAK_MODEL_UPDATES}
    assert saved["last_eval_h"].shape == (args.hypothesis_dim,)

    # the ALH flags reach the plug-in
    assert made[0] == (True, args.adaptive)  # ALH-a collects with the adaptive h'
    assert made[1:] == [(True, args.adaptation)] * 2  # evaluation adapts unless --no-adaptation
    assert set(localized) == {(args.detach, args.localization)}
    if args.detach:
        assert len(localized) == CRITIC_UPDATES  # one h' per update, for the critic, the actor and alpha steps
        assert (n_critic_params, n_actor_params) == (12, 8)
    else:
        # no-detach: the encoder is in both optimizers, and h' is rebuilt (same multisets) for every actor step
        assert len(localized) == CRITIC_UPDATES + ACTOR_STEPS
        assert (n_critic_params, n_actor_params) == (12 + 6, 8 + 6)


def test_smoke_run_on_hopper(sac, tmp_path):
    args = tiny_args(sac, tmp_path, env_id="Hopper-v4", hypothesis_hidden_dim=32, total_timesteps=250,
                     eval_frequency=250, adaptive=True)
    rows = sac.main(args)
    assert [r["step"] for r in rows] == [250]
    run = run_dir_of(tmp_path)
    tags = scalars(run)
    assert "losses/actor_loss" in tags and "losses/alpha_loss" in tags and "hypothesis/weak_model_loss" in tags
    saved = torch.load(run / "sac_alh.cleanrl_model", weights_only=True)
    assert saved["actor"]["fc1.weight"].shape == (64, 11 + 64) and saved["actor"]["fc_logstd.weight"].shape == (3, 64)


def test_bias_scheme_samples_training_actions_from_the_policy_after_warm_up(sac, tmp_path):
    sac.main(tiny_args(sac, tmp_path, bias_scheme=True, adaptive=True, total_timesteps=160, eval_frequency=160,
                       checkpoint_frequency=160, save_model=False))
    actions = torch.load(run_dir_of(tmp_path) / "checkpoint.pt", weights_only=False)["replay_buffer"]["data"][
        "actions"].flatten()
    assert torch.all(actions[:100] == 0) and len(set(actions[100:].tolist())) == 60  # SAC's own exploration


# ---------------------------------------------------------------------------------------------
# The hypothesis the agent collects with, evaluation


@pytest.mark.parametrize("authors_rollout", [False, True])
def test_alh_g_collects_with_the_live_h0_or_with_the_authors_stale_h(sac, tmp_path, monkeypatch, authors_rollout):
    # the only calls of get_action on one row are the rollout's (training batches have 32, evaluation is
    # deterministic): steps 100..259
    rollout_h, get_action = [], sac.Actor.get_action

    def spy(self, x, h=None):
        if len(x) == 1:
            rollout_h.append(h.clone())
        return get_action(self, x, h)

    monkeypatch.setattr(sac.Actor, "get_action", spy)
    sac.main(tiny_args(sac, tmp_path, total_timesteps=260, eval_frequency=200, checkpoint_frequency=260,
                       save_model=False, authors_rollout=authors_rollout))
    ckpt = torch.load(run_dir_of(tmp_path) / "checkpoint.pt", weights_only=False)
    assert len(rollout_h) == 160
    stale = ckpt["last_eval_h"].reshape(1, -1)  # left by the evaluation at step 200
    after_eval = torch.cat(rollout_h[100:])
    if authors_rollout:
        assert torch.equal(after_eval, stale.expand(60, -1))
    else:
        # the live h_0: the last weak-model update was at step 250, before the collection of steps 250..259
        h0 = ckpt["hypothesis_model"]["h0"].reshape(1, -1)
        assert torch.equal(torch.cat(rollout_h[151:]), h0.expand(9, -1))
        assert not torch.equal(after_eval[-1:], stale)


def test_evaluation_is_deterministic_and_draws_no_random_numbers(sac, tmp_path):
    env = gym.make("MultiNormEnv-v0")
    actor = sac.Actor(1, env.action_space, 64, hidden_dim=16)
    model = HypothesisModel(1, 1, hidden_dim=16)
    args = tiny_args(sac, tmp_path, eval_episodes=2)
    inputs = run_inputs(env.observation_space, args)
    state = torch.get_rng_state()
    first = sac.evaluate(actor, model, args, 99, inputs)
    assert torch.equal(torch.get_rng_state(), state)
    second = sac.evaluate(actor, model, args, 99, inputs)
    assert first[0] == second[0] and np.array_equal(first[2], second[2])


def test_same_seed_same_run_value_curves_change_nothing_and_other_seed_differs(sac, tmp_path):
    common = dict(total_timesteps=300, eval_frequency=100, save_model=False)
    a = sac.main(tiny_args(sac, tmp_path / "a", **common))
    b = sac.main(tiny_args(sac, tmp_path / "b", **common, save_value_curves=True, checkpoint_frequency=300))
    c = sac.main(tiny_args(sac, tmp_path / "c", **common, seed=2))
    assert a == b and a != c
    run = run_dir_of(tmp_path / "b")
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    with np.load(run / "value_curves.npz") as v:
        assert v["steps"].tolist() == [100, 200, 300] and v["raw"].shape == v["normalised"].shape == (3, 601)
        scaling = BoundedObsScaling(gym.make("MultiNormEnv-v0").observation_space)
        qf1, qf2 = sac.SoftQNetwork(1, 1, 64, 64), sac.SoftQNetwork(1, 1, 64, 64)
        qf1.load_state_dict(ckpt["qf1"])
        qf2.load_state_dict(ckpt["qf2"])
        raw, _ = multinorm_value_curve(value_reader([qf1, qf2], ckpt["last_eval_h"], "cpu", scaling))
        np.testing.assert_array_equal(v["raw"][-1], raw)  # min(Q1, Q2) with the h' the last evaluation left


# ---------------------------------------------------------------------------------------------
# Checkpoint / resume


@pytest.mark.parametrize("env_id", ["MultiNormEnv-v0", "Hopper-v4"])
def test_resume_gives_identical_evaluations(sac, tmp_path, env_id):
    common = dict(env_id=env_id, adaptive=True, total_timesteps=400, eval_frequency=100, learning_starts=150,
                  hypothesis_hidden_dim=32)
    sac.main(tiny_args(sac, tmp_path / "full", **common))
    sac.main(tiny_args(sac, tmp_path / "half", **{**common, "total_timesteps": 250, "checkpoint_frequency": 250}))
    half = run_dir_of(tmp_path / "half")
    sac.main(tiny_args(sac, tmp_path / "half", **common, resume=str(half / "checkpoint.pt")))
    full = run_dir_of(tmp_path / "full")
    assert read_eval_csv(half) == read_eval_csv(full)
    assert len(read_eval_csv(half).splitlines()) == 5
    a = torch.load(full / "sac_alh.cleanrl_model", weights_only=True)
    b = torch.load(half / "sac_alh.cleanrl_model", weights_only=True)
    assert torch.equal(a["log_alpha"], b["log_alpha"])
    for net in ["actor", "qf1", "qf2", "qf1_target", "qf2_target"]:
        for name, value in a[net].items():
            assert torch.equal(value, b[net][name]), (net, name)
    for name, value in a["hypothesis_model"].items():
        assert torch.equal(value, b["hypothesis_model"][name]), name


def test_resume_refuses_other_algorithm_flags_and_other_scripts(sac, tmp_path):
    sac.main(tiny_args(sac, tmp_path, total_timesteps=150, checkpoint_frequency=150, save_model=False))
    ckpt = run_dir_of(tmp_path) / "checkpoint.pt"
    with pytest.raises(ConfigError, match="--q-lr"):
        sac.main(tiny_args(sac, tmp_path, total_timesteps=300, q_lr=0.5, resume=str(ckpt)))
    td3_ckpt = tmp_path / "td3.pt"
    torch.save({"script": "td3_alh", "args": {}, "actor": {}, "step": 1, "envs": {}}, td3_ckpt)
    with pytest.raises(ConfigError, match="is not a sac_alh.py checkpoint"):
        sac.main(tiny_args(sac, tmp_path, resume=str(td3_ckpt)))


# ---------------------------------------------------------------------------------------------
# Evaluation of a saved model, NaN check


@pytest.fixture(scope="module")
def trained(sac, tmp_path_factory, cli):
    """One short ALH-a run with a saved model and a checkpoint, for the evaluation and CLI tests."""
    runs = tmp_path_factory.mktemp("trained")
    sac.main(tiny_args(sac, runs, total_timesteps=200, adaptive=True, hidden_dim=24, checkpoint_frequency=200))
    run = run_dir_of(runs)
    cli.submit("evaluate", "--evaluate-model", str(run / "sac_alh.cleanrl_model"), "--eval-episodes", "2",
               "--no-cuda")
    return run / "sac_alh.cleanrl_model", run / "checkpoint.pt"


def test_evaluate_model_reads_the_widths_and_reports_mean_and_std(sac, trained, capsys):
    model_path, ckpt_path = trained
    adaptive = sac.evaluate_model(sac.Args(evaluate_model=str(model_path), eval_episodes=3, cuda=False))
    fixed = sac.evaluate_model(sac.Args(evaluate_model=str(model_path), eval_episodes=3,
                                             adaptation=False, cuda=False))
    out = capsys.readouterr().out
    assert "adaptive h'" in out and "fixed h_0" in out
    assert f"mean return {np.mean(adaptive):.2f} +- {np.std(adaptive):.2f}" in out
    assert len(adaptive) == len(fixed) == 3
    # a training checkpoint holds pickled envs: --evaluate-model loads only safe model files
    with pytest.raises(ConfigError, match="holds pickled objects .* --save-model"):
        sac.evaluate_model(sac.Args(evaluate_model=str(ckpt_path), eval_episodes=3, cuda=False))


def test_nan_loss_stops_with_loss_name_and_step_and_keeps_checkpoint(sac, tmp_path):
    if "SACNaNRewardEnv-v0" not in gym.registry:
        gym.register("SACNaNRewardEnv-v0", entry_point=NaNRewardEnv, max_episode_steps=50,
                     disable_env_checker=True)
    args = tiny_args(sac, tmp_path, env_id="SACNaNRewardEnv-v0", checkpoint_frequency=100, save_model=False)
    with pytest.raises(FloatingPointError, match=r"loss \w+ became nan at step 149"):
        sac.main(args)
    ckpt = torch.load(run_dir_of(tmp_path) / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 100  # written before the first update; nothing written after the failure


def test_optional_extras_missing_are_clear_errors(sac, tmp_path):
    if importlib.util.find_spec("moviepy") is None:
        with pytest.raises(ConfigError, match="--capture-video needs moviepy"):
            sac.main(tiny_args(sac, tmp_path, capture_video=True))
    if importlib.util.find_spec("wandb") is None:
        with pytest.raises(ConfigError, match="--track needs wandb"):
            sac.main(tiny_args(sac, tmp_path, track=True))


def test_non_positive_values_are_caught_in_process(sac, tmp_path):
    for field in ["total_timesteps", "q_lr", "policy_lr", "target_network_frequency", "delta_mem"]:
        with pytest.raises(ConfigError, match=field.replace("_", "-")):
            sac.check_args(replace(tiny_args(sac, tmp_path), **{field: 0}))


# ---------------------------------------------------------------------------------------------
# Command line. Each case is its own `python sac_alh.py ...` process (the script copied alone into a folder),
# run by a background thread one after another while the in-process tests above run.

BAD_FLAGS = {
    "learning-starts-below-batch": (["--learning-starts", "100", "--batch-size", "256"],
                                    "--learning-starts (100) must be at least --batch-size (256)"),
    "mini-batch-above-batch": (["--batch-size", "64", "--learning-starts", "64", "--mini-batch-size", "65"],
                               "--mini-batch-size must be in [1, --batch-size = 64], got 65."),
    "negative-alpha": (["--no-autotune", "--alpha", "-0.1"], "--alpha must be a finite non-negative number"),
    "zero-q-lr": (["--q-lr", "0"], "--q-lr must be positive, got 0.0."),
    "unknown-env": (["--env-id", "NoSuchEnv-v9"], "unknown environment id 'NoSuchEnv-v9'"),
    "discrete-actions": (["--env-id", "CartPole-v1"],
                         "CartPole-v1 has a Discrete action space; SAC needs a continuous (Box) action space."),
    "bias-scheme-elsewhere": (["--env-id", "Hopper-v4", "--bias-scheme"],
                              "--bias-scheme only applies to MultiNormEnv-v0"),
    "value-curves-elsewhere": (["--env-id", "Hopper-v4", "--save-value-curves"],
                               "--save-value-curves only applies to MultiNormEnv-v0"),
    "corrupt-resume": (["--resume", "{corrupt}"], "the file is corrupt or not a checkpoint"),
}


@pytest.fixture(scope="module", autouse=True)
def cli(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    corrupt = folder / "corrupt.pt"
    corrupt.write_bytes(b"\x00not a checkpoint at all")
    runner = CommandLine(folder, SCRIPT)
    runner.submit("help", "--help")
    for name, (flags, _) in BAD_FLAGS.items():
        runner.submit(name, *[f.format(corrupt=corrupt) for f in flags], "--total-timesteps", "10", "--runs-dir",
                      str(folder / "runs"))
    yield runner
    runner.executor.shutdown(wait=True, cancel_futures=True)


@pytest.mark.parametrize("case", BAD_FLAGS)
def test_bad_flags_end_with_one_clear_sentence(cli, case):
    result = cli.result(case)
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    (line,) = [line for line in result.stderr.splitlines() if "error" in line]
    assert line.startswith("sac_alh.py: error: ") and BAD_FLAGS[case][1] in line, result.stderr


def test_evaluate_model_from_the_command_line(cli, trained):
    result = cli.result("evaluate")
    assert result.returncode == 0, result.stderr
    assert re.search(r"MultiNormEnv-v0, 2 episodes, adaptive h': mean return -?\d+\.\d+ \+- \d+\.\d+",
                     result.stdout), result.stdout


def test_help_lists_every_field_with_its_docstring(sac, cli):
    result = cli.result("help")
    assert result.returncode == 0, result.stderr
    text = " ".join(result.stdout.replace("│", " ").split())
    docs = field_docstrings(SCRIPT)
    assert set(docs) == {f.name for f in fields(sac.Args)}
    for name, doc in docs.items():
        assert f"--{name.replace('_', '-')}" in text, name
        assert doc in text, (name, doc)
