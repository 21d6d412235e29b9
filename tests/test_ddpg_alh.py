import ast
import importlib.util
import re
from dataclasses import fields, replace

import gymnasium as gym
import numpy as np
import pytest
import torch

from cleanrl_alh.plumbing.errors import ConfigError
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

SCRIPT = ROOT / "cleanrl_alh" / "ddpg_alh.py"
TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=32, eval_frequency=150, eval_episodes=1, log_frequency=50, progress=False,
            save_model=True, cuda=False)
# With TINY: updates at steps 100..299, the actor's every policy_frequency = 2 steps, the weak model's every
# delta_mem = 10 steps.
CRITIC_UPDATES, ACTOR_UPDATES, WEAK_MODEL_UPDATES = 200, 100, 20


@pytest.fixture(scope="module")
def ddpg():
    return importlib.import_module("cleanrl_alh.ddpg_alh")


def tiny_args(ddpg, tmp_path, **overrides):
    return ddpg.Args(**{**TINY, "runs_dir": str(tmp_path), **overrides})


# ---------------------------------------------------------------------------------------------
# The script alone, its Args


def test_script_is_standalone():
    """A researcher copies ddpg_alh.py alone into a project with this distribution installed: from here it
    may import only the plug-in (alh_wrappers) and the shared run plumbing (cleanrl_alh.plumbing), which imports the
    project's envs package only for MultiNormEnv-v0, so that the copy runs beside a project's own envs package."""
    tree = ast.parse(SCRIPT.read_text())
    modules = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    modules |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    ours = {m for m in modules if m.split(".")[0] in {"alh_wrappers", "envs", "cleanrl_alh", "td3_alh", "tests"}}
    assert {m for m in ours if not m.startswith("cleanrl_alh.plumbing.")} == {"alh_wrappers"}


def test_args_are_cleanrl_ddpg_defaults_without_td3_fields(ddpg):
    args = ddpg.Args()
    names = {f.name for f in fields(ddpg.Args)}
    assert not names & {"policy_noise", "noise_clip"}
    assert (args.env_id, args.total_timesteps, args.learning_rate, args.buffer_size, args.gamma, args.tau,
            args.batch_size, args.exploration_noise, args.learning_starts, args.policy_frequency) == (
        "Hopper-v4", 1000000, 3e-4, 1000000, 0.99, 0.005, 256, 0.1, 25000, 2)
    assert args.exp_name == "ddpg_alh"


def test_args_match_td3_alh_except_td3_only_fields(ddpg, td3):
    """The two agents must differ in the algorithm only: same flags, same ALH defaults."""
    td3_only = {"policy_noise", "noise_clip", "stand_in_hypothesis"}
    td3_fields = {f.name: f.default for f in fields(td3.Args) if f.name not in td3_only}
    ddpg_fields = {f.name: f.default for f in fields(ddpg.Args)}
    assert ddpg_fields.pop("exp_name") == "ddpg_alh" and td3_fields.pop("exp_name") == "td3_alh"
    assert ddpg_fields == td3_fields


def test_one_critic_of_cleanrl_shape(ddpg):
    qf = ddpg.QNetwork(11, 3, 64)
    assert [(m.in_features, m.out_features) for m in (qf.fc1, qf.fc2, qf.fc3)] == [(78, 256), (256, 256), (256, 1)]
    env = gym.make("MultiNormEnv-v0")
    actor = ddpg.Actor(1, env.action_space, 64)
    out = actor(torch.zeros(5, 1), torch.zeros(5, 64))
    assert out.shape == (5, 1) and out.abs().max() <= 6
    assert actor.action_scale.tolist() == [6.0] and actor.action_bias.tolist() == [0.0]


# ---------------------------------------------------------------------------------------------
# Smoke runs

VARIANTS = {
    "ALH-g": {},
    "ALH-a": {"adaptive": True},
    "no-detach": {"detach": False},
    "no-localization": {"localization": False},
    "no-adaptation": {"adaptation": False},
    "plain-DDPG": {"hypothesis": False},
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_smoke_run_on_multinorm(ddpg, tmp_path, monkeypatch, variant):
    made, localized = spy_on_plugin(ddpg, monkeypatch)
    args = tiny_args(ddpg, tmp_path, checkpoint_frequency=TINY["total_timesteps"], **VARIANTS[variant])
    rows = ddpg.main(args)
    run = run_dir_of(tmp_path)

    # evaluation: eval.csv has a row per evaluation
    assert [r["step"] for r in rows] == [150, 300]
    csv_lines = read_eval_csv(run).splitlines()
    assert csv_lines[0] == "step,mean,std,return_0" and [line.split(",")[0] for line in csv_lines[1:]] == ["150", "300"]

    # logging: DDPG's tags, and no TD3 ones
    tags = scalars(run)
    for tag in ["losses/qf1_values", "losses/qf1_loss", "losses/actor_loss", "charts/SPS",
                "charts/episodic_return", "eval/episodic_return", "eval/episodic_return_std"]:
        assert tag in tags, tag
    assert len(tags["losses/qf1_loss"]) == CRITIC_UPDATES // TINY["log_frequency"]
    assert not {"losses/qf2_loss", "losses/qf_loss", "losses/qf2_values"} & set(tags)

    # gradient updates: each optimizer took one step per update, and the targets trail the online nets
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ckpt["script"] == "ddpg_alh" and ckpt["step"] == TINY["total_timesteps"]
    assert adam_steps(ckpt["q_optimizer"]) == {CRITIC_UPDATES}
    assert adam_steps(ckpt["actor_optimizer"]) == {ACTOR_UPDATES}
    for net in ["actor", "qf1"]:
        target = ckpt[f"{net}_target" if net == "qf1" else f"target_{net}"]
        assert not torch.equal(ckpt[net]["fc1.weight"], target["fc1.weight"]), net

    # --save-model: the file exists and loads into the script's networks
    saved = torch.load(run / "ddpg_alh.cleanrl_model", weights_only=True)
    assert saved["script"] == "ddpg_alh"
    assert {"actor", "qf1", "target_actor", "qf1_target"} <= set(saved) and "qf2" not in saved
    h_dim = args.hypothesis_dim if args.hypothesis else 0
    action_space = gym.make(args.env_id).action_space
    ddpg.Actor(1, action_space, h_dim).load_state_dict(saved["actor"])
    ddpg.QNetwork(1, 1, h_dim).load_state_dict(saved["qf1"])

    n_critic_params = len(ckpt["q_optimizer"]["param_groups"][0]["params"])
    if not args.hypothesis:
        assert "hypothesis_model" not in saved and not any(t.startswith("hypothesis/") for t in tags)
        assert [with_model for with_model, _ in made] == [False] * 3 and localized == []
        assert n_critic_params == 6
        return

    # the weak model was updated every delta_mem updates; h_0 left zero
    for tag in ["hypothesis/weak_model_loss", "hypothesis/distance_h1", "hypothesis/distance_h2",
                "hypothesis/diversity", "hypothesis/h0_distance", "hypothesis/h0_norm"]:
        assert tag in tags, tag
    assert tags["hypothesis/h0_norm"][-1] > 0
    assert adam_steps(ckpt["hypothesis_optimizers"]["optimizer"]) == {WEAK_MODEL_UPDATES}
    assert adam_steps(ckpt["hypothesis_optimizers"]["h0_optimizer"]) == {WEAK_MODEL_UPDATES}
    assert saved["hypothesis_model"]["h0"].norm() > 0
    assert saved["last_eval_h"].shape == (args.hypothesis_dim,)
    n_encoder_params = 6

    # the ALH flags reach the plug-in
    assert made[0] == (True, args.adaptive)  # ALH-a collects with the adaptive h'
    assert made[1:] == [(True, args.adaptation)] * 2  # evaluation adapts unless --no-adaptation
    assert set(localized) == {(args.detach, args.localization)}
    if args.detach:
        assert len(localized) == CRITIC_UPDATES
        assert n_critic_params == 6
    else:
        # no-detach: the encoder is in both optimizers, and h' is rebuilt for every actor step
        assert len(localized) == CRITIC_UPDATES + ACTOR_UPDATES
        assert n_critic_params == 6 + n_encoder_params
        assert len(ckpt["actor_optimizer"]["param_groups"][0]["params"]) == 6 + n_encoder_params


@pytest.mark.parametrize("variant", ["ALH-a"])
def test_smoke_run_on_hopper(ddpg, tmp_path, variant):
    args = tiny_args(ddpg, tmp_path, env_id="Hopper-v4", total_timesteps=250, eval_frequency=250,
                     **VARIANTS[variant])
    rows = ddpg.main(args)
    assert [r["step"] for r in rows] == [250]
    run = run_dir_of(tmp_path)
    tags = scalars(run)
    assert "losses/actor_loss" in tags and "hypothesis/weak_model_loss" in tags
    saved = torch.load(run / "ddpg_alh.cleanrl_model", weights_only=True)
    assert saved["actor"]["fc1.weight"].shape == (256, 11 + 64)
    assert not torch.equal(saved["qf1"]["fc1.weight"], saved["qf1_target"]["fc1.weight"])


# ---------------------------------------------------------------------------------------------
# Checkpoint / resume


@pytest.mark.parametrize("env_id", ["MultiNormEnv-v0", "Hopper-v4"])
def test_resume_gives_identical_evaluations(ddpg, tmp_path, env_id):
    common = dict(env_id=env_id, adaptive=True, total_timesteps=400, eval_frequency=100, learning_starts=150)
    ddpg.main(tiny_args(ddpg, tmp_path / "full", **common))
    ddpg.main(tiny_args(ddpg, tmp_path / "half", **{**common, "total_timesteps": 200, "checkpoint_frequency": 200}))
    half = run_dir_of(tmp_path / "half")
    ddpg.main(tiny_args(ddpg, tmp_path / "half", **common, resume=str(half / "checkpoint.pt")))
    full = run_dir_of(tmp_path / "full")
    assert read_eval_csv(half) == read_eval_csv(full)
    assert len(read_eval_csv(half).splitlines()) == 5
    a = torch.load(full / "ddpg_alh.cleanrl_model", weights_only=True)
    b = torch.load(half / "ddpg_alh.cleanrl_model", weights_only=True)
    for net in ["actor", "qf1", "target_actor", "qf1_target"]:
        for name, value in a[net].items():
            assert torch.equal(value, b[net][name]), (net, name)
    for name, value in a["hypothesis_model"].items():
        assert torch.equal(value, b["hypothesis_model"][name]), name


def test_value_curves_of_the_one_critic_change_nothing_else(ddpg, tmp_path):
    common = dict(adaptive=True, save_model=False, eval_frequency=100)
    ddpg.main(tiny_args(ddpg, tmp_path / "without", **common))
    ddpg.main(tiny_args(ddpg, tmp_path / "with", save_value_curves=True, **common))
    run = run_dir_of(tmp_path / "with")
    assert read_eval_csv(run) == read_eval_csv(run_dir_of(tmp_path / "without"))
    with np.load(run / "value_curves.npz") as v:
        assert v["steps"].tolist() == [100, 200, 300] and v["raw"].shape == (3, 601)
        assert np.allclose(v["normalised"].max(axis=1), 1) and np.allclose(v["normalised"].min(axis=1), 0)


def test_resume_refuses_other_algorithm_flags_and_other_scripts(ddpg, tmp_path):
    ddpg.main(tiny_args(ddpg, tmp_path, total_timesteps=150, checkpoint_frequency=150, save_model=False))
    ckpt = run_dir_of(tmp_path) / "checkpoint.pt"
    with pytest.raises(ConfigError, match="--gamma"):
        ddpg.main(tiny_args(ddpg, tmp_path, total_timesteps=300, gamma=0.5, resume=str(ckpt)))
    td3_ckpt = tmp_path / "td3.pt"
    torch.save({"script": "td3_alh", "args": {}, "actor": {}, "step": 1, "envs": {}}, td3_ckpt)
    with pytest.raises(ConfigError, match="is not a ddpg_alh.py checkpoint"):
        ddpg.main(tiny_args(ddpg, tmp_path, resume=str(td3_ckpt)))


# ---------------------------------------------------------------------------------------------
# Evaluation of a saved model, NaN check


@pytest.fixture(scope="module")
def trained(ddpg, tmp_path_factory, cli):
    """One short ALH-a run with a saved model and a checkpoint, for the evaluation and CLI tests."""
    runs = tmp_path_factory.mktemp("trained")
    ddpg.main(tiny_args(ddpg, runs, total_timesteps=200, adaptive=True, checkpoint_frequency=200))
    run = run_dir_of(runs)
    cli.submit("evaluate", "--evaluate-model", str(run / "ddpg_alh.cleanrl_model"), "--eval-episodes", "2",
               "--no-cuda")
    return run / "ddpg_alh.cleanrl_model", run / "checkpoint.pt"


def test_evaluate_model_reports_mean_and_std(ddpg, trained, capsys):
    model_path, ckpt_path = trained
    adaptive = ddpg.evaluate_model(ddpg.Args(evaluate_model=str(model_path), eval_episodes=3, cuda=False))
    fixed = ddpg.evaluate_model(ddpg.Args(evaluate_model=str(model_path), eval_episodes=3,
                                               adaptation=False, cuda=False))
    out = capsys.readouterr().out
    assert "adaptive h'" in out and "fixed h_0" in out
    assert f"mean return {np.mean(adaptive):.2f} +- {np.std(adaptive):.2f}" in out
    assert len(adaptive) == len(fixed) == 3
    # a training checkpoint holds pickled envs: --evaluate-model loads only safe model files
    with pytest.raises(ConfigError, match="holds pickled objects .* --save-model"):
        ddpg.evaluate_model(ddpg.Args(evaluate_model=str(ckpt_path), eval_episodes=3, cuda=False))


def test_nan_loss_stops_with_loss_name_and_step_and_keeps_checkpoint(ddpg, tmp_path):
    if "DDPGNaNRewardEnv-v0" not in gym.registry:
        gym.register("DDPGNaNRewardEnv-v0", entry_point=NaNRewardEnv, max_episode_steps=50,
                     disable_env_checker=True)
    args = tiny_args(ddpg, tmp_path, env_id="DDPGNaNRewardEnv-v0", checkpoint_frequency=100, save_model=False)
    with pytest.raises(FloatingPointError, match=r"loss \w+ became nan at step 149"):
        ddpg.main(args)
    ckpt = torch.load(run_dir_of(tmp_path) / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 100  # written before the first update; nothing written after the failure


def test_optional_extras_missing_are_clear_errors(ddpg, tmp_path):
    if importlib.util.find_spec("moviepy") is None:
        with pytest.raises(ConfigError, match="--capture-video needs moviepy"):
            ddpg.main(tiny_args(ddpg, tmp_path, capture_video=True))
    if importlib.util.find_spec("wandb") is None:
        with pytest.raises(ConfigError, match="--track needs wandb"):
            ddpg.main(tiny_args(ddpg, tmp_path, track=True))


def test_corrupt_or_missing_checkpoint_for_evaluation_is_a_clear_error(ddpg, tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"\x00not a checkpoint at all")
    with pytest.raises(ConfigError, match="the file is corrupt or not a checkpoint"):
        ddpg.evaluate_model(ddpg.Args(evaluate_model=str(bad), cuda=False))
    with pytest.raises(ConfigError, match="does not exist"):
        ddpg.evaluate_model(ddpg.Args(evaluate_model=str(tmp_path / "missing.pt"), cuda=False))


def test_non_positive_values_are_caught_in_process(ddpg, tmp_path):
    for field in ["total_timesteps", "buffer_size", "eval_episodes", "delta_mem", "hypothesis_hidden_dim"]:
        with pytest.raises(ConfigError, match=field.replace("_", "-")):
            ddpg.check_args(replace(tiny_args(ddpg, tmp_path), **{field: 0}))


# ---------------------------------------------------------------------------------------------
# Command line. Each case is its own `python ddpg_alh.py ...` process, run by a background thread one
# after another while the in-process tests above run: a process spends ~2 s of CPU importing torch.

BAD_FLAGS = {
    "learning-starts-below-batch": (["--learning-starts", "100", "--batch-size", "256"],
                                    "--learning-starts (100) must be at least --batch-size (256)"),
    "mini-batch-above-batch": (["--batch-size", "64", "--learning-starts", "64", "--mini-batch-size", "65"],
                               "--mini-batch-size must be in [1, --batch-size = 64], got 65."),
    "non-positive-size": (["--batch-size", "0"], "--batch-size must be positive, got 0."),
    "unknown-env": (["--env-id", "NoSuchEnv-v9"], "unknown environment id 'NoSuchEnv-v9'"),
    "discrete-actions": (["--env-id", "CartPole-v1"],
                         "CartPole-v1 has a Discrete action space; DDPG needs a continuous (Box) action space."),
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
    assert line.startswith("ddpg_alh.py: error: ") and BAD_FLAGS[case][1] in line, result.stderr


def test_evaluate_model_from_the_command_line(cli, trained):
    result = cli.result("evaluate")
    assert result.returncode == 0, result.stderr
    assert re.search(r"MultiNormEnv-v0, 2 episodes, adaptive h': mean return -?\d+\.\d+ \+- \d+\.\d+",
                     result.stdout), result.stdout


def test_help_lists_every_field_with_its_docstring(ddpg, cli):
    result = cli.result("help")
    assert result.returncode == 0, result.stderr
    text = " ".join(result.stdout.replace("│", " ").split())
    docs = field_docstrings(SCRIPT)
    assert set(docs) == {f.name for f in fields(ddpg.Args)}
    for name, doc in docs.items():
        assert f"--{name.replace('_', '-')}" in text, name
        assert doc in text, (name, doc)
