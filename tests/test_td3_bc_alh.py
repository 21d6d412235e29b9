import dataclasses
import importlib
import json
import math
import os
import shlex
import subprocess
import sys
import typing
import warnings

import gymnasium as gym
import minari
import numpy as np
import pytest
import torch
import tyro
from minari.data_collector import EpisodeBuffer

from alh_wrappers import HypothesisModel
from cleanrl_alh.plumbing import minari_datasets
from cleanrl_alh.plumbing.command_line import parse_command_line
from cleanrl_alh.plumbing.errors import ConfigError
from experiments.offline import make_datasets
from tests.conftest import (
    ROOT,
    UNAVOIDABLE_CHECK_ENV_WARNINGS,
    check_env_strict,
    read_eval_csv,
    run_dir_of,
    scalars,
    spy_on_localized,
)

SCRIPT = ROOT / "cleanrl_alh" / "td3_bc_alh.py"
DATASET = "test/hopper/tiny-v0"
EPISODE_STEPS = 20  # the dataset's env spec: evaluation episodes stay as short as the dataset's
REF = (-20.272305, 3234.3)  # D4RL's hopper reference returns
TINY = ["--dataset-id", DATASET, "--batch-size", "32", "--total-timesteps", "40", "--eval-frequency", "20",
        "--eval-episodes", "1", "--log-frequency", "10", "--hidden-dim", "16", "--no-progress", "--no-cuda",
        "--torch-threads", "1"]
SMALL_HYPOTHESIS = ["--hypothesis-hidden-dim", "16"]


@pytest.fixture(scope="session")
def bc():
    return importlib.import_module("cleanrl_alh.td3_bc_alh")


def random_hopper_episodes():
    """Short random Hopper episodes, at least one cut by the time limit and one terminated (it fell)."""
    env = gym.make("Hopper-v4", max_episode_steps=EPISODE_STEPS)
    env.action_space.seed(0)
    episodes = []
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        ep = {"observations": [obs], "actions": [], "rewards": [], "terminations": [], "truncations": []}
        done = False
        while not done:
            action = env.action_space.sample()
            obs, reward, terminated, truncated, _ = env.step(action)
            for key, value in [("observations", obs), ("actions", action), ("rewards", reward),
                               ("terminations", terminated), ("truncations", truncated)]:
                ep[key].append(value)
            done = terminated or truncated
        episodes.append({key: np.asarray(value) for key, value in ep.items()})
        kinds = {(e["terminations"][-1], e["truncations"][-1]) for e in episodes}
        if len(episodes) >= 4 and kinds == {(True, False), (False, True)}:
            return env, episodes
    raise AssertionError("random Hopper episodes gave no mix of terminated and truncated episodes")


def buffers(episodes):
    return [EpisodeBuffer(id=i, **ep) for i, ep in enumerate(episodes)]


@pytest.fixture(scope="session")
def datasets(tmp_path_factory):
    """A MINARI_DATASETS_PATH with a Hopper dataset (with and without reference scores) and two that
    cannot work: a Discrete action space, and no env to recover."""
    root = tmp_path_factory.mktemp("minari")
    env, episodes = random_hopper_episodes()
    about = dict(algorithm_name="random", author="tests", author_email="tests@example.org", code_permalink="tests",
                 description="tiny random Hopper episodes")
    with pytest.MonkeyPatch.context() as mp, warnings.catch_warnings():
        # the last two datasets have no env on purpose, which minari warns about
        warnings.filterwarnings("ignore", message=".*(`eval_env` is set to None|env_spec is None)")
        mp.setenv("MINARI_DATASETS_PATH", str(root))
        minari.create_dataset_from_buffers(DATASET, buffers(episodes), env=env, eval_env=env.spec,
                                           ref_min_score=REF[0], ref_max_score=REF[1], **about)
        minari.create_dataset_from_buffers("test/hopper/noref-v0", buffers(episodes), env=env, eval_env=env.spec,
                                           **about)
        minari.create_dataset_from_buffers("test/hopper/noenv-v0", buffers(episodes), eval_env=None,
                                           observation_space=env.observation_space,
                                           action_space=env.action_space, **about)
        discrete = [{**ep, "actions": np.zeros(len(ep["actions"]), np.int64)} for ep in episodes]
        minari.create_dataset_from_buffers("test/discrete/tiny-v0", buffers(discrete), eval_env=None,
                                           observation_space=env.observation_space,
                                           action_space=gym.spaces.Discrete(3), **about)
    return root, episodes


@pytest.fixture(autouse=True)
def minari_path(monkeypatch, datasets):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(datasets[0]))


def parse(bc, tmp_path, *flags):
    return tyro.cli(bc.Args, args=[*TINY, "--runs-dir", str(tmp_path), *flags])


def test_loader_gives_exact_flat_arrays(bc, datasets):
    episodes = datasets[1]
    data = bc.flatten_episodes(bc.load_dataset(DATASET)[0])
    def flat(key, part=slice(None)):
        return np.concatenate([e[key][part] for e in episodes]).astype(np.float32)

    np.testing.assert_array_equal(data["obs"], flat("observations", slice(None, -1)))
    np.testing.assert_array_equal(data["next_obs"], flat("observations", slice(1, None)))
    np.testing.assert_array_equal(data["actions"], flat("actions"))
    np.testing.assert_array_equal(data["rewards"][:, 0], flat("rewards"))
    assert all(a.dtype == np.float32 for a in data.values()) and data["dones"].shape == data["rewards"].shape
    ends = np.cumsum([len(e["rewards"]) for e in episodes]) - 1
    for i, (e, end) in enumerate(zip(episodes, ends, strict=True)):
        # the next state of an episode's last step is its true final observation, never the next episode's first
        np.testing.assert_array_equal(data["next_obs"][end], e["observations"][-1].astype(np.float32))
        if i + 1 < len(episodes):
            assert not np.array_equal(data["next_obs"][end], data["obs"][end + 1])
        # done on termination only: a time-out bootstraps
        assert data["dones"][end, 0] == float(e["terminations"][-1])
    assert data["dones"].sum() == sum(e["terminations"][-1] for e in episodes)
    assert any(e["truncations"][-1] for e in episodes)


def test_one_normalisation_reaches_buffer_evaluation_saved_model_and_evaluate_model(bc, tmp_path, monkeypatch):
    seen = {"buffers": [], "eval_stats": []}
    to_tensors, make_eval_env = bc.to_tensors, bc.make_eval_env

    def spy_buffer(*args, **kwargs):
        seen["buffers"].append(to_tensors(*args, **kwargs))
        return seen["buffers"][-1]

    def spy_env(env_spec, obs_mean, obs_std, *args, **kwargs):
        seen["eval_stats"].append((obs_mean, obs_std))
        return make_eval_env(env_spec, obs_mean, obs_std, *args, **kwargs)

    monkeypatch.setattr(bc, "to_tensors", spy_buffer)
    monkeypatch.setattr(bc, "make_eval_env", spy_env)
    bc.main(parse(bc, tmp_path, *SMALL_HYPOTHESIS, "--save-model"))
    dataset, env_spec = bc.load_dataset(DATASET)
    data = bc.flatten_episodes(dataset)
    mean, std = data["obs"].mean(0), data["obs"].std(0) + 1e-3
    (buffer,) = seen["buffers"]
    torch.testing.assert_close(buffer["obs"], torch.as_tensor((data["obs"] - mean) / std))
    torch.testing.assert_close(buffer["next_obs"], torch.as_tensor((data["next_obs"] - mean) / std))
    torch.testing.assert_close(buffer["rewards"], torch.as_tensor(data["rewards"]))  # rewards stay raw
    assert len(seen["eval_stats"]) == 2  # two evaluations, both with the training statistics
    for eval_mean, eval_std in seen["eval_stats"]:
        np.testing.assert_allclose(eval_mean, mean, rtol=1e-6)
        np.testing.assert_allclose(eval_std, std, rtol=1e-6)
    saved = torch.load(run_dir_of(tmp_path) / "td3_bc_alh.cleanrl_model", weights_only=True)
    np.testing.assert_allclose(saved["obs_mean"].numpy(), mean, rtol=1e-6)
    np.testing.assert_allclose(saved["obs_std"].numpy(), std, rtol=1e-6)
    assert saved["dataset_id"] == DATASET and (saved["ref_min_score"], saved["ref_max_score"]) == REF

    # the evaluation env shows the policy normalised states, and h' adapts on them with the raw reward
    model = HypothesisModel(11, 3, hidden_dim=16)
    with torch.no_grad():
        model.h0.normal_()
    env = make_eval_env(env_spec, saved["obs_mean"].numpy(), saved["obs_std"].numpy(), model)
    raw_env = dataset.recover_environment(eval_env=True)
    obs, _ = env.reset(seed=5)
    raw, _ = raw_env.reset(seed=5)
    np.testing.assert_allclose(obs[:11], (raw - mean) / std, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(obs[11:], model.h0.detach().numpy())
    action = np.full(3, 0.3, np.float32)
    obs2, reward, *_ = env.step(action)
    raw2, raw_reward, *_ = raw_env.step(action)
    assert reward == raw_reward
    np.testing.assert_allclose(obs2[:11], (raw2 - mean) / std, rtol=1e-5, atol=1e-5)
    x = torch.as_tensor(np.concatenate([obs[:11], action, [reward]]), dtype=torch.float32)
    np.testing.assert_allclose(obs2[11:], model.incremental(model.h0.detach(), x).detach().numpy(), atol=1e-6)

    seen["eval_stats"].clear()
    path = str(run_dir_of(tmp_path) / "td3_bc_alh.cleanrl_model")
    bc.evaluate_model(bc.Args(evaluate_model=path, eval_episodes=1, cuda=False))
    ((eval_mean, eval_std),) = seen["eval_stats"]
    np.testing.assert_array_equal(eval_mean, saved["obs_mean"].numpy())
    np.testing.assert_array_equal(eval_std, saved["obs_std"].numpy())


def test_no_normalize_states_keeps_raw_states(bc):
    obs = np.random.default_rng(0).normal(3.0, 2.0, (50, 4)).astype(np.float32)
    mean, std = bc.state_statistics(obs, normalize=False)
    assert not mean.any() and (std == 1).all()
    mean, std = bc.state_statistics(obs, normalize=True)
    np.testing.assert_allclose(std, obs.std(0) + 1e-3)



def test_the_evaluation_env_alone_and_with_the_hypothesis_wrapper_passes_check_env(bc):
    spec = gym.spec("Hopper-v4")
    mean, std = np.full(11, 0.5, np.float32), np.full(11, 2.0, np.float32)
    model = HypothesisModel(11, 3, hidden_dim=16)
    for env in (bc.make_eval_env(spec, mean, std), bc.make_eval_env(spec, mean, std, model),
                bc.make_eval_env(spec, mean, std, model, adaptive=False)):
        check_env_strict(env, allowed=UNAVOIDABLE_CHECK_ENV_WARNINGS, skip_render_check=True)
    obs, _ = bc.make_eval_env(spec, mean, std, model).reset(seed=4)
    raw, _ = gym.make(spec).reset(seed=4)
    np.testing.assert_allclose(obs[:11], (raw - 0.5) / 2.0, rtol=1e-6)  # the training statistics, then h'
    assert obs.shape == (11 + 64,)

VARIANTS = {
    "ALH+BC": [*SMALL_HYPOTHESIS],
    "ALH": ["--no-bc", *SMALL_HYPOTHESIS],
    "TD3+BC": ["--no-hypothesis"],
    "BC": ["--bc-only"],
    "no-detach": ["--no-detach", *SMALL_HYPOTHESIS],
    "no-localization": ["--no-localization", *SMALL_HYPOTHESIS],
    "no-adaptation": ["--no-adaptation", *SMALL_HYPOTHESIS],
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_smoke_run_of_every_method_and_ablation(bc, tmp_path, capsys, monkeypatch, variant):
    # spies: how the script asks the plug-in for h', and whether its evaluation envs adapt h'
    localized, adaptive, make_eval_env = spy_on_localized(bc, monkeypatch), [], bc.make_eval_env

    def spy_make_eval_env(env_spec, obs_mean, obs_std, model=None, adaptive_h=True, reset_h=True):
        adaptive.append(adaptive_h)
        return make_eval_env(env_spec, obs_mean, obs_std, model, adaptive_h, reset_h)

    monkeypatch.setattr(bc, "make_eval_env", spy_make_eval_env)
    args = parse(bc, tmp_path, "--save-model", *VARIANTS[variant])
    rows = bc.main(args)
    assert [r["step"] for r in rows] == [20, 40]
    run = run_dir_of(tmp_path)
    assert run.name.startswith("test_hopper_tiny-v0__td3_bc_alh__1__")
    lines = read_eval_csv(run).splitlines()
    assert lines[0] == "step,mean,std,score_mean,score_std,return_0" and len(lines) == 3
    step, mean, _, score_mean, *_ = map(float, lines[2].split(","))
    assert step == 40 and math.isclose(score_mean, 100 * (mean - REF[0]) / (REF[1] - REF[0]), rel_tol=1e-5)
    out = capsys.readouterr().out
    assert "step=20 eval_return=" in out and " +- " in out and "normalized_score=" in out
    tags = scalars(run)
    for tag in ["losses/actor_loss", "charts/SPS", "eval/episodic_return", "eval/episodic_return_std",
                "eval/normalized_score"]:
        assert tag in tags, tag
    critic, hypothesis = not args.bc_only, args.hypothesis and not args.bc_only
    for tag in ["losses/qf1_loss", "losses/qf2_loss", "losses/qf_loss", "losses/qf1_values"]:
        assert (tag in tags) == critic, tag
    assert ("losses/bc_loss" in tags) == args.bc
    assert ("losses/lambda" in tags) == (args.bc and critic)
    assert ("hypothesis/weak_model_loss" in tags) == hypothesis
    saved = torch.load(run / "td3_bc_alh.cleanrl_model", weights_only=True)  # tensors and plain containers only
    assert ({"qf1", "qf2", "target_actor", "qf1_target", "qf2_target"} <= set(saved)) == critic
    assert ("hypothesis_model" in saved) == hypothesis
    # every layer at --hidden-dim 16; h widens the first layers only where a hypothesis is trained (not with --bc-only)
    h_dim = args.hypothesis_dim if hypothesis else 0
    for net in [k for k in saved if k in ("actor", "target_actor") or k.startswith("qf")]:
        weights = {k: tuple(v.shape) for k, v in saved[net].items() if k.endswith("weight")}
        first = 11 + h_dim + (0 if "actor" in net else 3)  # Hopper: 11 state dimensions, 3 action dimensions
        head = ("fc_mu.weight", (3, 16)) if "actor" in net else ("fc3.weight", (1, 16))
        assert weights == {"fc1.weight": (16, first), "fc2.weight": (16, 16), head[0]: head[1]}, net
    if hypothesis:
        assert tags["hypothesis/h0_norm"][-1] > 0  # the weak model was updated
        # the ablation flags reach the plug-in and the evaluation env
        assert set(localized) == {(args.detach, args.localization)}
        assert adaptive == [args.adaptation] * 2
    else:
        assert localized == []
    if critic:
        # targets trail the online networks after soft updates
        assert not torch.equal(saved["actor"]["fc1.weight"], saved["target_actor"]["fc1.weight"])


def test_resume_gives_identical_evaluations(bc, tmp_path):
    bc.main(parse(bc, tmp_path / "full", *SMALL_HYPOTHESIS, "--checkpoint-frequency", "20"))
    half_args = ["--checkpoint-frequency", "20", *SMALL_HYPOTHESIS]
    bc.main(parse(bc, tmp_path / "half", *half_args, "--total-timesteps", "20"))
    half = run_dir_of(tmp_path / "half")
    assert read_eval_csv(half).count("\n") == 2
    bc.main(parse(bc, tmp_path / "half", *half_args, "--resume", str(half / "checkpoint.pt")))
    assert read_eval_csv(half) == read_eval_csv(run_dir_of(tmp_path / "full"))
    assert read_eval_csv(half).count("\n") == 3
    assert len(scalars(half)["eval/normalized_score"]) == 2  # purge_step: each step once in TensorBoard


def test_resume_alone_continues_with_the_checkpoints_flags_in_the_folder_it_was_moved_to(bc, tmp_path):
    bc.main(parse(bc, tmp_path / "full", *SMALL_HYPOTHESIS, "--checkpoint-frequency", "20"))
    bc.main(parse(bc, tmp_path / "half", *SMALL_HYPOTHESIS, "--checkpoint-frequency", "20", "--total-timesteps", "20"))
    moved = tmp_path / "moved" / run_dir_of(tmp_path / "half").name
    moved.parent.mkdir()
    run_dir_of(tmp_path / "half").rename(moved)
    # the flags of the first part, a longer budget beside --resume: the run's own 20 steps would be done already
    args = parse_command_line(bc.Args, "td3_bc_alh", ["--resume", str(moved / "checkpoint.pt"),
                                                         "--total-timesteps", str(parse(bc, tmp_path).total_timesteps)])
    assert args.hypothesis_hidden_dim == parse(bc, tmp_path, *SMALL_HYPOTHESIS).hypothesis_hidden_dim
    bc.main(args)
    assert read_eval_csv(moved) == read_eval_csv(run_dir_of(tmp_path / "full"))
    with pytest.raises(ConfigError, match="must be at least the checkpoint's step"):
        bc.main(parse_command_line(bc.Args, "td3_bc_alh", ["--resume", str(moved / "checkpoint.pt"),
                                                              "--total-timesteps", "10"]))


def test_resume_refuses_other_algorithm_flags(bc, tmp_path):
    bc.main(parse(bc, tmp_path, "--no-hypothesis", "--total-timesteps", "20", "--checkpoint-frequency", "20"))
    ckpt = str(run_dir_of(tmp_path) / "checkpoint.pt")
    with pytest.raises(ConfigError, match="--alpha (1.0 )?differs? from the checkpoint's"):
        bc.main(parse(bc, tmp_path, "--no-hypothesis", "--alpha", "1.0", "--resume", ckpt))


def test_evaluate_model_prints_return_and_normalized_score(bc, tmp_path, capsys):
    bc.main(parse(bc, tmp_path, *SMALL_HYPOTHESIS, "--save-model", "--total-timesteps", "20",
                  "--checkpoint-frequency", "20"))
    run = run_dir_of(tmp_path)
    returns = bc.evaluate_model(bc.Args(evaluate_model=str(run / "td3_bc_alh.cleanrl_model"),
                                             eval_episodes=2, cuda=False))
    out = capsys.readouterr().out
    assert len(returns) == 2 and "adaptive h'" in out and "mean return" in out and "normalized score" in out
    with pytest.raises(ConfigError, match="pass a model file written by --save-model"):
        bc.evaluate_model(bc.Args(evaluate_model=str(run / "checkpoint.pt"), cuda=False))


@pytest.fixture(scope="module")
def models(bc, datasets, tmp_path_factory):
    """Model files (--save-model) of ALH+BC and of TD3+BC (no hypotheses), 20 gradient steps each."""
    paths = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MINARI_DATASETS_PATH", str(datasets[0]))
        for name, flags in {"ALH+BC": SMALL_HYPOTHESIS, "TD3+BC": ["--no-hypothesis"]}.items():
            runs = tmp_path_factory.mktemp("models")
            bc.main(parse(bc, runs, *flags, "--save-model", "--total-timesteps", "20"))
            paths[name] = str(run_dir_of(runs) / "td3_bc_alh.cleanrl_model")
    return paths


def one_sentence(error):
    text = str(error.value)
    assert text.endswith(".") and "\n" not in text
    return text


def test_evaluate_model_needs_the_model_file_alone(bc, models, tmp_path, monkeypatch):
    saved = torch.load(models["ALH+BC"], weights_only=True)
    spec = json.loads(saved["env_spec"])  # the dataset's evaluation env, its time limit included
    assert (spec["id"], spec["max_episode_steps"]) == ("Hopper-v4", EPISODE_STEPS)
    args = bc.Args(evaluate_model=models["ALH+BC"], eval_episodes=2, cuda=False)
    with_dataset = bc.evaluate_model(args)
    assert len(with_dataset) == 2
    # a file without the env (not a model file of this version) is one sentence
    other = bc.Args(evaluate_model=str(tmp_path / "other.cleanrl_model"), eval_episodes=2, cuda=False)
    torch.save({key: value for key, value in saved.items() if key != "env_spec"}, other.evaluate_model)
    with pytest.raises(ConfigError) as error:
        bc.evaluate_model(other)
    assert one_sentence(error) == (f"{other.evaluate_model!r} keeps no evaluation environment: it is not a "
                                   "td3_bc_alh.py model file of this version.")

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "no_datasets"))
    with monkeypatch.context() as mp:
        for name in ("load_dataset", "list_local_datasets"):
            mp.setattr(minari, name, lambda *a, **k: pytest.fail("the evaluation opened the datasets"))
        assert bc.evaluate_model(args) == with_dataset


@pytest.mark.parametrize("model, flags, message", [
    ("ALH+BC", ["--eval-episodes", "0"], "--eval-episodes must be positive, got 0."),
    ("ALH+BC", ["--seed", "-1"], "--seed must be"),
    ("ALH+BC", ["--dataset-id", "test/hopper/noref-v0"],
     "--evaluate-model takes the model's flags from its file, so --dataset-id cannot apply; drop it."),
    ("ALH+BC", ["--hidden-dim", "8", "--no-hypothesis"], "so --no-hypothesis, --hidden-dim cannot apply; drop them."),
    ("TD3+BC", ["--no-adaptation"], "holds a model without hypotheses, so --no-adaptation cannot apply; drop it."),
])
def test_evaluate_model_checks_its_flags(bc, models, model, flags, message):
    args = tyro.cli(bc.Args, args=["--evaluate-model", models[model], "--no-cuda", *flags])
    with pytest.raises(ConfigError) as error:
        bc.evaluate_model(args)
    assert message in one_sentence(error)


def renamed(state, old, new):
    return {new if key == old else key: value for key, value in state.items()}


@pytest.mark.parametrize("change, message", [
    # layers renamed, resized, or a network dropped, as another version of the script could write them
    (lambda s: {**s, "actor": renamed(s["actor"], "fc_mu.weight", "fc3.weight")},
     "does not fit the networks of this td3_bc_alh.py (actor: RuntimeError); it was written by another version"),
    (lambda s: {**s, "actor": {**s["actor"], "fc1.weight": s["actor"]["fc1.weight"][:, :5]}},
     "(actor: RuntimeError); it was written by another version of the script"),
    (lambda s: {key: value for key, value in s.items() if key != "hypothesis_model"},
     "(hypothesis_model: KeyError); it was written by another version of the script"),
    (lambda s: {**s, "obs_mean": s["obs_mean"][:5], "obs_std": s["obs_std"][:5]},
     "observes the shape (11,), its state statistics have 5 dimensions; it was written by another version"),
    # an env this machine cannot make (its package is not installed), or a spec that is not one
    (lambda s: {**s, "env_spec": s["env_spec"].replace("gymnasium.envs.mujoco.hopper_v4", "no_such_package")},
     "cannot make the evaluation environment that"),
    (lambda s: {**s, "env_spec": "Hopper-v4"}, "cannot make the evaluation environment that"),
])
def test_model_file_from_another_version_is_one_sentence(bc, models, tmp_path, change, message):
    path = tmp_path / "other.cleanrl_model"
    torch.save(change(torch.load(models["ALH+BC"], weights_only=True)), path)
    with pytest.raises(ConfigError) as error:
        bc.evaluate_model(bc.Args(evaluate_model=str(path), eval_episodes=1, cuda=False))
    assert message in one_sentence(error)


def test_command_line_evaluate_checkpoint_with_zero_episodes_is_one_line(models):
    result = subprocess.run([sys.executable, str(SCRIPT), "--evaluate-model", models["ALH+BC"], "--eval-episodes",
                             "0"], capture_output=True, text=True, timeout=120, cwd=ROOT,
                            env={**os.environ, "COLUMNS": "400"})
    assert result.returncode != 0 and "mean return" not in result.stdout
    assert result.stderr.strip().splitlines() == ["td3_bc_alh.py: error: --eval-episodes must be positive, got 0."]


@pytest.mark.parametrize("dataset_id, hint", [
    ("alh-small/hopper/medium-v0",
     "make it with `python -m experiments.offline.make_datasets --dataset-id alh-small/hopper/medium-v0`"),
    ("alh-mine/hopper/medium-v0",
     "make it with `python -m experiments.offline.make_datasets --dataset-id alh-mine/hopper/medium-v0` (or "
     "again with the command that made it)."),
    ("mujoco/hopper/medium-v0", "get it with `minari download mujoco/hopper/medium-v0` where there is internet."),
])
def test_missing_dataset_hint_fits_the_id(bc, tmp_path, dataset_id, hint):
    with pytest.raises(ConfigError) as error:
        bc.main(parse(bc, tmp_path, "--dataset-id", dataset_id))
    text = one_sentence(error)
    assert text.startswith(f"no Minari dataset {dataset_id!r} in ") and hint in text
    assert ("minari download" in text) == (not dataset_id.startswith("alh-"))
    assert ("experiments.offline.make_datasets" in text) == dataset_id.startswith("alh-")


def test_make_datasets_hint_is_the_command_that_makes_that_dataset(bc):
    for preset in make_datasets.PRESETS:
        for env_id in make_datasets.ENV_NAMES:
            for kind in make_datasets.KINDS:
                dataset_id = make_datasets.dataset_id(f"alh-{preset}", env_id, kind)
                hint = minari_datasets.dataset_hint(dataset_id)
                assert "make it with `" in hint, dataset_id
                python, dash_m, module, *argv = shlex.split(hint.split("`")[1])
                assert (python, dash_m, module) == ("python", "-m", "experiments.offline.make_datasets")
                opts = make_datasets.parse_args(argv)
                assert opts.envs == [env_id] and kind in opts.kinds, dataset_id
                assert make_datasets.dataset_id(opts.namespace, env_id, kind) == dataset_id
    # an id of no preset: the command says what to do in one sentence
    with pytest.raises(SystemExit):
        make_datasets.parse_args(["--dataset-id", "alh-mine/hopper/medium-v0"])


def test_authors_rollout_resets_h_once_per_evaluation(bc, tmp_path, monkeypatch):
    resets = []
    make_eval_env = bc.make_eval_env

    def spy(env_spec, obs_mean, obs_std, model=None, adaptive=True, reset_h=True):
        resets.append(reset_h)
        return make_eval_env(env_spec, obs_mean, obs_std, model, adaptive, reset_h)

    monkeypatch.setattr(bc, "make_eval_env", spy)
    bc.main(parse(bc, tmp_path / "ours", *SMALL_HYPOTHESIS, "--total-timesteps", "20"))
    bc.main(parse(bc, tmp_path / "authors", *SMALL_HYPOTHESIS, "--total-timesteps", "20", "--authors-rollout"))
    assert resets == [True, False]


def test_dataset_without_reference_scores_reports_raw_returns(bc, tmp_path, capsys):
    bc.main(parse(bc, tmp_path, "--no-hypothesis", "--dataset-id", "test/hopper/noref-v0"))
    out = capsys.readouterr().out
    assert out.count("no usable reference scores") == 1 and "normalized_score" not in out
    run = run_dir_of(tmp_path)
    assert read_eval_csv(run).splitlines()[0] == "step,mean,std,return_0"
    tags = scalars(run)
    assert "eval/episodic_return" in tags and "eval/normalized_score" not in tags


def test_nan_loss_stops_with_loss_name_and_step(bc, tmp_path, monkeypatch):
    flatten = bc.flatten_episodes

    def huge_rewards(dataset):
        data = flatten(dataset)
        return {**data, "rewards": np.full_like(data["rewards"], 3e38)}  # finite, but Q errors overflow

    monkeypatch.setattr(bc, "flatten_episodes", huge_rewards)
    with pytest.raises(FloatingPointError, match=r"loss qf1_loss became (inf|nan) at step 9"):
        bc.main(parse(bc, tmp_path, "--no-hypothesis"))


@pytest.mark.parametrize("flags, message", [
    (["--dataset-id", "test/none-v0"], "no Minari dataset 'test/none-v0' in "),
    (["--dataset-id", "test/discrete/tiny-v0"], "has the action space Discrete(3); this script needs a flat Box"),
    (["--dataset-id", "test/hopper/noenv-v0"], "cannot recover the evaluation environment of the dataset"),
    (["--bc-only", "--no-bc"], "--bc-only and --no-bc contradict each other"),
    (["--bc-only", "--no-detach"], "--bc-only trains no critic and no hypothesis, so --no-detach cannot apply"),
    (["--bc-only", "--hypothesis-dim", "8"], "so --hypothesis-dim cannot apply"),
    (["--bc-only", "--authors-rollout"], "so --authors-rollout cannot apply"),
    (["--no-hypothesis", "--no-localization"], "--no-localization only applies to an agent with hypotheses"),
    (["--mini-batch-size", "33"], "--mini-batch-size must be in [1, --batch-size = 32], got 33"),
    (["--batch-size", "2"], "--batch-size must be at least 3 with hypotheses"),
    (["--gamma", "1.5"], "--gamma must be in [0, 1], got 1.5"),
    (["--resume", "/nonexistent/checkpoint.pt"], "checkpoint '/nonexistent/checkpoint.pt' does not exist"),
])
def test_bad_input_is_one_clear_sentence(bc, tmp_path, flags, message):
    with pytest.raises(ConfigError) as error:
        bc.main(parse(bc, tmp_path, *flags))
    text = str(error.value)
    assert message in text and text.endswith(".") and "\n" not in text
    assert not any(tmp_path.iterdir())  # refused before a run folder exists
    if "none-v0" in flags[-1]:
        assert DATASET in text and "`minari download test/none-v0`" in text and "make_datasets" not in text


def test_every_numeric_flag_is_range_checked(bc, tmp_path):
    hints = typing.get_type_hints(bc.Args)
    numeric = [f.name for f in dataclasses.fields(bc.Args) if hints[f.name] in (int, float, int | None, float | None)]
    assert set(numeric) == set(bc.NUMERIC_RULES)
    base = parse(bc, tmp_path)
    for name in numeric:
        bad = [-1] + ([float("nan")] if float in typing.get_args(hints[name]) + (hints[name],) else [])
        for value in bad:
            with pytest.raises(ConfigError, match=f"--{name.replace('_', '-')} must be"):
                bc.check_args(dataclasses.replace(base, **{name: value}))


def test_corrupt_checkpoint_is_a_clear_error(bc, tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"\x00not a checkpoint at all")
    with pytest.raises(ConfigError, match="is corrupt or not a checkpoint"):
        bc.main(parse(bc, tmp_path / "runs", "--resume", str(bad)))
    with pytest.raises(ConfigError, match="is corrupt or not a checkpoint"):
        bc.evaluate_model(bc.Args(evaluate_model=str(bad), cuda=False))


def test_command_line_bad_flag_prints_one_line_without_traceback():
    result = subprocess.run([sys.executable, str(SCRIPT), "--batch-size", "0"], capture_output=True, text=True,
                            timeout=120, cwd=ROOT, env={**os.environ, "COLUMNS": "400"})
    assert result.returncode != 0
    assert result.stderr.strip().splitlines() == ["td3_bc_alh.py: error: --batch-size must be positive, got 0."]
