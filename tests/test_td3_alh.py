import json
import os
import subprocess
import sys
from dataclasses import fields, replace

import gymnasium as gym
import numpy as np
import pytest
import torch

from alh_wrappers import HypothesisModel
from cleanrl_alh.plumbing.errors import ConfigError
from tests.conftest import (
    ROOT,
    NaNRewardEnv,
    adam_steps,
    field_docstrings,
    read_eval_csv,
    run_dir_of,
    scalars,
    spy_on_plugin,
)

SCRIPT = ROOT / "cleanrl_alh" / "td3_alh.py"
TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, eval_frequency=100, eval_episodes=2, log_frequency=50, progress=False,
            save_model=True, cuda=False, torch_threads=1)


def tiny_args(td3, tmp_path, **overrides):
    return td3.Args(**{**TINY, "runs_dir": str(tmp_path), **overrides})


VARIANTS = {
    "ALH-g": {},
    "ALH-a": {"adaptive": True},
    "no-detach": {"detach": False},
    "no-localization": {"localization": False},
    "no-adaptation": {"adaptation": False},
    "plain-TD3": {"hypothesis": False},
    "bias-scheme": {"bias_scheme": True, "adaptive": True},
    "truncation-as-terminal": {"truncation_as_terminal": True},
}


CRITIC_UPDATES, ACTOR_UPDATES, WEAK_MODEL_UPDATES = 200, 100, 20  # TINY: 300 steps, 100 warm-up, d = 2, delta_mem 10


@pytest.mark.parametrize("variant", VARIANTS)
def test_smoke_run_on_multinorm(td3, tmp_path, monkeypatch, variant):
    made, localized = spy_on_plugin(td3, monkeypatch)
    args = tiny_args(td3, tmp_path, checkpoint_frequency=TINY["total_timesteps"], **VARIANTS[variant])
    rows = td3.main(args)
    run = run_dir_of(tmp_path)
    assert [r["step"] for r in rows] == [100, 200, 300]
    csv_lines = read_eval_csv(run).splitlines()
    assert csv_lines[0] == "step,mean,std,return_0,return_1" and len(csv_lines) == 4
    tags = scalars(run)
    for tag in ["losses/qf1_loss", "losses/qf2_loss", "losses/actor_loss", "losses/qf1_values", "charts/SPS",
                "eval/episodic_return", "charts/episodic_return"]:
        assert tag in tags, tag

    # gradient updates: one optimizer step per critic update, one actor step every policy_frequency
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ckpt["script"] == "td3_alh" and ckpt["step"] == TINY["total_timesteps"]
    assert adam_steps(ckpt["q_optimizer"]) == {CRITIC_UPDATES}
    assert adam_steps(ckpt["actor_optimizer"]) == {ACTOR_UPDATES}
    saved = torch.load(run / "td3_alh.cleanrl_model", weights_only=True)
    assert {"actor", "qf1", "qf2", "target_actor", "qf1_target", "qf2_target"} <= set(saved)
    # targets trail the online networks after soft updates
    assert not torch.equal(saved["actor"]["fc1.weight"], saved["target_actor"]["fc1.weight"])
    # the optimizers hold the networks' parameters, and M's encoder too only under no-detach
    h_dim = 64 if args.hypothesis else 0
    actor, qf = td3.Actor(1, gym.make(args.env_id).action_space, h_dim), td3.TwinQNetwork(1, 1, h_dim)
    n_encoder = len(list(HypothesisModel(1, 1, hidden_dim=16).encoder.parameters()))
    extra = n_encoder if args.hypothesis and not args.detach else 0
    assert len(ckpt["q_optimizer"]["param_groups"][0]["params"]) == len(list(qf.parameters())) + extra
    assert len(ckpt["actor_optimizer"]["param_groups"][0]["params"]) == len(list(actor.parameters())) + extra
    if not args.hypothesis:
        assert "hypothesis_model" not in saved and not any(t.startswith("hypothesis/") for t in tags)
        assert [with_model for with_model, _ in made] == [False] * 4 and localized == []
        return
    assert tags["hypothesis/h0_norm"][-1] > 0  # h_0 starts at zero: the weak model was updated
    for tag in ["hypothesis/weak_model_loss", "hypothesis/diversity", "hypothesis/distance_h1"]:
        assert tag in tags, tag
    assert adam_steps(ckpt["hypothesis_optimizers"]["optimizer"]) == {WEAK_MODEL_UPDATES}
    assert saved["hypothesis_model"]["h0"].norm() > 0
    assert saved["last_eval_h"].shape == (64,)

    # the ALH flags reach the plug-in
    assert made[0] == (True, args.adaptive)  # ALH-a collects with the adaptive h'
    assert made[1:] == [(True, args.adaptation)] * 3  # evaluation adapts unless --no-adaptation
    assert set(localized) == {(args.detach, args.localization)}
    # no-detach: h' is rebuilt (the critic step changed M) for every actor step
    assert len(localized) == CRITIC_UPDATES + (0 if args.detach else ACTOR_UPDATES)


@pytest.mark.parametrize("variant", ["ALH-a", "plain-TD3"])
def test_smoke_run_on_hopper(td3, tmp_path, variant):
    args = tiny_args(td3, tmp_path, env_id="Hopper-v4", hypothesis_hidden_dim=32, total_timesteps=250,
                     eval_frequency=250, eval_episodes=1, **VARIANTS[variant])
    rows = td3.main(args)
    assert [r["step"] for r in rows] == [250]
    assert "losses/actor_loss" in scalars(run_dir_of(tmp_path))


@pytest.mark.parametrize("env_id, extra", [("MultiNormEnv-v0", {}),
                                           ("Hopper-v4", {"hypothesis_hidden_dim": 32})])
def test_resume_gives_identical_evaluations(td3, tmp_path, env_id, extra):
    common = dict(env_id=env_id, adaptive=True, total_timesteps=400, eval_frequency=100, learning_starts=150,
                  save_model=False, **extra)
    td3.main(tiny_args(td3, tmp_path / "full", **common))
    td3.main(tiny_args(td3, tmp_path / "half", **{**common, "total_timesteps": 250, "checkpoint_frequency": 250}))
    half = run_dir_of(tmp_path / "half")
    td3.main(tiny_args(td3, tmp_path / "half", **common, resume=str(half / "checkpoint.pt")))
    assert read_eval_csv(half) == read_eval_csv(run_dir_of(tmp_path / "full"))
    assert len(read_eval_csv(half).splitlines()) == 5


def test_value_curves_at_every_evaluation_change_nothing_else_and_survive_a_resume(td3, tmp_path):
    common = dict(adaptive=True, total_timesteps=400, eval_frequency=100, learning_starts=150, save_model=False)
    td3.main(tiny_args(td3, tmp_path / "without", **common))
    td3.main(tiny_args(td3, tmp_path / "full", save_value_curves=True, **common))
    full = run_dir_of(tmp_path / "full")
    assert read_eval_csv(full) == read_eval_csv(run_dir_of(tmp_path / "without"))
    with np.load(full / "value_curves.npz") as v:
        assert v["steps"].tolist() == [100, 200, 300, 400] and v["raw"].shape == v["normalised"].shape == (4, 601)
        assert np.allclose(v["normalised"].min(axis=1), 0) and np.allclose(v["normalised"].max(axis=1), 1)
        curves = v["raw"]
    half_args = dict(save_value_curves=True, **{**common, "total_timesteps": 250, "checkpoint_frequency": 250})
    td3.main(tiny_args(td3, tmp_path / "half", **half_args))
    half = run_dir_of(tmp_path / "half")
    td3.main(tiny_args(td3, tmp_path / "half", save_value_curves=True, **common, resume=str(half / "checkpoint.pt")))
    with np.load(half / "value_curves.npz") as v:
        np.testing.assert_array_equal(v["raw"], curves)


def test_checkpoint_holds_only_the_filled_part_of_the_replay_buffer(td3, tmp_path):
    td3.main(tiny_args(td3, tmp_path, buffer_size=1_000_000, total_timesteps=150, checkpoint_frequency=150,
                       save_model=False))
    ckpt = run_dir_of(tmp_path) / "checkpoint.pt"
    # networks and Adam states take about 4 MB; the preallocated 1M-row buffer alone would add 20 MB
    assert ckpt.stat().st_size < 8_000_000
    assert torch.load(ckpt, weights_only=False)["replay_buffer"]["data"]["obs"].shape == (150, 1)


def test_capture_video_records_training_episodes(td3, tmp_path):
    pytest.importorskip("moviepy")
    td3.main(tiny_args(td3, tmp_path, capture_video=True, total_timesteps=200, checkpoint_frequency=200,
                       save_model=False))
    videos = list((run_dir_of(tmp_path) / "videos").glob("*.mp4"))
    assert videos and all(v.stat().st_size > 0 for v in videos)


def test_resume_refuses_other_algorithm_flags(td3, tmp_path):
    td3.main(tiny_args(td3, tmp_path, total_timesteps=150, checkpoint_frequency=150, save_model=False))
    ckpt = run_dir_of(tmp_path) / "checkpoint.pt"
    with pytest.raises(ConfigError, match="--gamma"):
        td3.main(tiny_args(td3, tmp_path, total_timesteps=300, gamma=0.5, resume=str(ckpt)))


def test_same_seed_same_run_and_other_seed_differs(td3, tmp_path):
    a = td3.main(tiny_args(td3, tmp_path / "a", save_model=False))
    b = td3.main(tiny_args(td3, tmp_path / "b", save_model=False))
    c = td3.main(tiny_args(td3, tmp_path / "c", save_model=False, seed=2))
    assert a == b and a != c


def test_evaluate_model_reports_mean_and_std(td3, tmp_path, capsys):
    td3.main(tiny_args(td3, tmp_path, total_timesteps=200, adaptive=True))
    path = str(run_dir_of(tmp_path) / "td3_alh.cleanrl_model")
    adaptive = td3.evaluate_model(td3.Args(evaluate_model=path, eval_episodes=3, cuda=False))
    fixed = td3.evaluate_model(td3.Args(evaluate_model=path, eval_episodes=3, adaptation=False,
                                             cuda=False))
    out = capsys.readouterr().out
    assert "adaptive h'" in out and "fixed h_0" in out and "mean return" in out and "+-" in out
    assert len(adaptive) == len(fixed) == 3 and adaptive != fixed


@pytest.mark.filterwarnings("ignore:.*The reward is a NaN value")
def test_nan_loss_stops_with_loss_name_and_step_and_keeps_checkpoint(td3, tmp_path):
    gym.register("NaNRewardEnv-v0", entry_point=NaNRewardEnv, max_episode_steps=50)
    ckpt_args = tiny_args(td3, tmp_path, env_id="NaNRewardEnv-v0", checkpoint_frequency=100, save_model=False)
    with pytest.raises(FloatingPointError, match=r"loss \w+ became nan at step 149"):
        td3.main(ckpt_args)
    ckpt = torch.load(run_dir_of(tmp_path) / "checkpoint.pt", weights_only=False)
    assert ckpt["step"] == 100  # written before the first update; nothing written after the failure
    # where it stopped, for an experiment grid that counts the stop as the run's result
    stopped = json.loads((run_dir_of(tmp_path) / "stopped.json").read_text())
    assert stopped["step"] == 149 and stopped["value"] == "nan" and stopped["loss"].endswith("_loss")


def cli(*flags):
    env = {**os.environ, "COLUMNS": "400"}
    return subprocess.run([sys.executable, str(SCRIPT), *flags], capture_output=True, text=True, env=env,
                          timeout=120)


@pytest.mark.parametrize("flags, message", [
    (["--learning-starts", "100", "--batch-size", "256"], "--learning-starts (100) must be at least --batch-size"),
    (["--mini-batch-size", "300"], "--mini-batch-size must be in [1, --batch-size = 256]"),
    (["--batch-size", "0"], "--batch-size must be positive"),
    (["--hypothesis-dim", "-4"], "--hypothesis-dim must be positive"),
    (["--learning-rate", "inf"], "--learning-rate must be positive and finite, got inf."),
    (["--env-id", "NoSuchEnv-v9"], "unknown environment id 'NoSuchEnv-v9'"),
    (["--env-id", "CartPole-v1"], "CartPole-v1 has a Discrete action space"),
    (["--env-id", "Hopper-v4", "--bias-scheme"], "--bias-scheme only applies to MultiNormEnv-v0"),
    (["--env-id", "Hopper-v4", "--save-value-curves"], "--save-value-curves only applies to MultiNormEnv-v0"),
    (["--resume", "/nonexistent/checkpoint.pt"], "checkpoint '/nonexistent/checkpoint.pt' does not exist"),
])
def test_bad_flags_end_with_one_clear_sentence(flags, message):
    result = cli(*flags, "--total-timesteps", "10", "--runs-dir", "/tmp/td3-alh-bad-flags")
    assert result.returncode != 0
    assert "Traceback" not in result.stderr
    assert f"td3_alh.py: error: {message}" in result.stderr


def test_corrupt_checkpoint_is_a_clear_error(tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"\x00not a checkpoint at all")
    for flag in ["--resume", "--evaluate-model"]:
        result = cli(flag, str(bad))
        assert result.returncode != 0 and "Traceback" not in result.stderr
        assert "is corrupt or not a checkpoint" in result.stderr


def test_help_lists_every_field_with_its_docstring(td3):
    result = cli("--help")
    assert result.returncode == 0
    text = " ".join(result.stdout.replace("│", " ").split())
    docs = field_docstrings(SCRIPT)
    assert set(docs) == {f.name for f in fields(td3.Args)}
    for name, doc in docs.items():
        assert f"--{name.replace('_', '-')}" in text, name
        assert doc[:40] in text, (name, doc)


def test_non_positive_values_are_caught_in_process(td3, tmp_path):
    for field in ["total_timesteps", "eval_episodes", "delta_mem", "hypothesis_hidden_dim"]:
        with pytest.raises(ConfigError, match=field.replace("_", "-")):
            td3.check_args(replace(tiny_args(td3, tmp_path), **{field: 0}))
