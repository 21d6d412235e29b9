"""What a new user meets first, alike in td3_alh.py, ddpg_alh.py and sac_alh.py: --resume PATH alone, any env id
gym.make takes, a copied script beside a foreign envs package, flags that contradict each other, and result files
with an ordinary file's mode."""

import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from cleanrl_alh.plumbing import run
from cleanrl_alh.plumbing.command_line import parse_command_line
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.files import save_atomically
from cleanrl_alh.plumbing.run import open_writer
from tests.conftest import ONLINE_SCRIPTS, ROOT, run_dir_of

TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, hidden_dim=32, eval_frequency=100, eval_episodes=2, log_frequency=50,
            progress=False, cuda=False, torch_threads=1)


def tiny_args(script, tmp_path, **overrides):
    return script.Args(**{**TINY, "runs_dir": str(tmp_path), **overrides})


def name_of(script):
    return os.path.basename(script.__file__)[: -len(".py")]


def interrupted_run(script, tmp_path, monkeypatch, **overrides):
    """A 400-step run stopped (as by Ctrl-C) at step 300, after its checkpoint of step 200; its run folder."""
    args = tiny_args(script, tmp_path, total_timesteps=400, checkpoint_frequency=200, **overrides)
    evaluate = script.evaluate

    def stopping(actor, model, run_args, eval_seed, *rest, **kw):
        if eval_seed == args.seed + 100_000 + 300:
            raise KeyboardInterrupt
        return evaluate(actor, model, run_args, eval_seed, *rest, **kw)

    writers = []

    def recorded_writer(*a, **kw):
        writers.append(open_writer(*a, **kw))
        return writers[-1]

    with monkeypatch.context() as patch:
        patch.setattr(script, "evaluate", stopping)
        patch.setattr(run, "open_writer", recorded_writer)
        with pytest.raises(KeyboardInterrupt):
            script.main(args)
    # the interpreter's exit flushes and closes it after a real Ctrl-C; here the test process goes on, and a
    # writer left open would write into the run folder after a test has moved it
    writers[0].close()
    return run_dir_of(tmp_path)


def eval_steps(run_dir):
    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return [e.step for e in acc.Scalars("eval/episodic_return")]


def test_resume_alone_continues_the_run_with_its_flags_in_the_folder_it_was_moved_to(script, tmp_path, monkeypatch):
    common = dict(adaptive=True, seed=3, save_model=True, save_eval_states=True)
    whole = script.main(tiny_args(script, tmp_path / "whole", total_timesteps=400, **common))
    run = interrupted_run(script, tmp_path / "first", monkeypatch, **common)
    moved = tmp_path / "elsewhere" / run.name
    moved.parent.mkdir()
    os.rename(run, moved)
    args = parse_command_line(script.Args, name_of(script), ["--resume", str(moved / "checkpoint.pt")])
    assert (args.total_timesteps, args.seed, args.hidden_dim, args.adaptive) == (400, 3, 32, True)
    assert script.main(args) == whole  # the same evaluations as the run that was never stopped
    assert sorted(p.name for p in moved.glob("*.cleanrl_model")) == [f"{name_of(script)}.cleanrl_model"]
    assert (moved / "eval.csv").read_text().count("\n") == 1 + 4 and (moved / "eval_states.npz").is_file()
    assert not (tmp_path / "first").exists() or not any((tmp_path / "first").iterdir())  # nothing went back
    # one TensorBoard curve in the moved folder, each step once
    steps = eval_steps(moved)
    assert len(steps) == len(set(steps)) and {299, 399} <= set(steps)


def test_a_flag_beside_resume_may_change_outputs_but_not_the_algorithm(script, tmp_path, monkeypatch):
    run = interrupted_run(script, tmp_path, monkeypatch, seed=3)
    ckpt = str(run / "checkpoint.pt")
    # the checkpoint's seed is 3: "--seed 1" is refused although 1 is the flag's default
    for flags, message in [(["--seed", "1"], "--seed 1 differs from the checkpoint's (--seed 3)"),
                           (["--gamma", "0.5", "--tau", "0.1"], "--gamma 0.5, --tau 0.1 differ from the checkpoint's")]:
        with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
            script.main(parse_command_line(script.Args, name_of(script), ["--resume", ckpt, *flags]))
    # run control and outputs may change: a longer budget, fewer evaluation episodes, a model file
    args = parse_command_line(script.Args, name_of(script), ["--resume", ckpt, "--total-timesteps", "500",
                                                             "--eval-episodes", "1", "--save-model"])
    rows = script.main(args)
    assert [r["step"] for r in rows] == [100, 200, 300, 400, 500] and len(rows[-1]["returns"]) == 1
    assert (run / f"{name_of(script)}.cleanrl_model").is_file()
    with pytest.raises(ConfigError, match="must be at least the checkpoint's step"):
        script.main(parse_command_line(script.Args, name_of(script), ["--resume", ckpt, "--total-timesteps", "150"]))


TINY_ENV_MODULE = '''
import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import register


class Drift(gym.Env):
    """A point that drifts by its action; reward: minus its distance from 0."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.x = (self.x + np.float32(action[0])).astype(np.float32)
        return self.x.copy(), -float(np.abs(self.x).sum()), False, False, {}


register(id="Drift-v0", entry_point=f"{__name__}:Drift", max_episode_steps=20)
'''


def test_env_ids_of_a_users_module_are_taken_as_gym_make_takes_them(script, tmp_path, monkeypatch):
    (tmp_path / "my_alh_envs.py").write_text(TINY_ENV_MODULE)
    (tmp_path / "broken_envs.py").write_text("raise ImportError('no physics engine here')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    rows = script.main(tiny_args(script, tmp_path / "runs", env_id="my_alh_envs:Drift-v0", adaptive=True))
    assert [r["step"] for r in rows] == [100, 200, 300]
    for env_id, message in [("broken_envs:Drift-v0", "cannot import module 'broken_envs'"),
                            ("no_such_module_here:Drift-v0", "cannot import module 'no_such_module_here'"),
                            ("my_alh_envs:Other-v0", "unknown environment id 'Other-v0' \\(importing 'my_alh_envs'"),
                            ("NoSuchEnv-v9", "unknown environment id 'NoSuchEnv-v9'")]:
        with pytest.raises(ConfigError, match=message) as error:
            script.check_args(tiny_args(script, tmp_path, env_id=env_id))
        assert "\n" not in str(error.value)


@pytest.mark.parametrize("name", ONLINE_SCRIPTS)
def test_a_copied_script_runs_beside_a_foreign_envs_package(tmp_path, name):
    """A research repository with its own envs package: the copied script runs there on any env but MultiNormEnv
    (which lives in this project's envs package), and says so in one sentence for MultiNormEnv."""
    (tmp_path / "envs").mkdir()
    (tmp_path / "envs" / "__init__.py").write_text("OUR_OWN_ENVS = True  # a research repository's own package\n")
    shutil.copy(ROOT / "cleanrl_alh" / f"{name}.py", tmp_path / f"{name}.py")
    tiny = ["--total-timesteps", "200", "--learning-starts", "100", "--batch-size", "32", "--eval-frequency", "200",
            "--eval-episodes", "1", "--hypothesis-hidden-dim", "16", "--hidden-dim", "32", "--no-progress",
            "--no-cuda", "--torch-threads", "1", "--adaptive"]
    run = subprocess.run([sys.executable, f"{name}.py", "--env-id", "Pendulum-v1", *tiny], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert (tmp_path / "runs").is_dir()
    multinorm = subprocess.run([sys.executable, f"{name}.py", "--env-id", "MultiNormEnv-v0", *tiny], cwd=tmp_path,
                               capture_output=True, text=True, timeout=300)
    assert multinorm.returncode != 0 and "Traceback" not in multinorm.stderr
    (line,) = multinorm.stderr.strip().splitlines()
    assert line.startswith(f"{name}.py: error: MultiNormEnv-v0 is registered by this project's envs package, but "
                           f"the envs package found here is another one ({tmp_path / 'envs' / '__init__.py'})")


def contradictions(script):
    """(flags over TINY, what the one sentence must say) for every pair of flags that contradict each other."""
    cases = [
        (dict(hypothesis=False, adaptive=True), "--adaptive only applies to an agent with hypotheses"),
        (dict(hypothesis=False, detach=False, localization=False), "--no-detach, --no-localization only apply"),
        (dict(hypothesis=False, adaptation=False), "--no-adaptation only applies"),
        (dict(hypothesis=False, authors_rollout=True), "--authors-rollout only applies"),
        (dict(total_timesteps=100, learning_starts=100, save_model=True), "no gradient update would happen"),
        (dict(seed=2**32), "--seed must be in \\[0, 4294967295\\]"),
    ]
    if hasattr(script.Args, "autotune"):
        cases.append((dict(alpha=0.5), "--alpha 0.5 is not used with --autotune"))
    return cases


def test_flags_that_contradict_each_other_are_one_sentence(script, tmp_path):
    for overrides, message in contradictions(script):
        with pytest.raises(ConfigError, match=message) as error:
            script.check_args(tiny_args(script, tmp_path, **overrides))
        assert "\n" not in str(error.value), overrides
    # what is not a contradiction: a plain agent with the grid's shared model sizes, alpha with --no-autotune,
    # a budget without updates when no model is saved
    fine = [dict(hypothesis=False, hypothesis_hidden_dim=64, mini_batch_size=16),
            dict(total_timesteps=100, learning_starts=100, save_model=False)]
    if hasattr(script.Args, "autotune"):
        fine.append(dict(alpha=0.5, autotune=False))
    for overrides in fine:
        script.check_args(tiny_args(script, tmp_path, **overrides))


@pytest.mark.parametrize("bad", [math.inf, -math.inf])
def test_infinite_floats_are_refused(script, tmp_path, bad):
    for name in ("gamma", "tau", "sigma", "hypothesis_learning_rate", "h0_learning_rate", "hypothesis_noise_scale"):
        with pytest.raises(ConfigError, match=f"--{name.replace('_', '-')} must be"):
            script.check_args(tiny_args(script, tmp_path, **{name: bad}))


def test_evaluate_model_checks_its_flags_and_refuses_files_of_another_version(script, tmp_path):
    script.main(tiny_args(script, tmp_path, save_model=True))
    model_file = next(run_dir_of(tmp_path).glob("*.cleanrl_model"))
    with pytest.raises(ConfigError, match="--eval-episodes must be positive, got 0"):
        script.evaluate_model(script.Args(evaluate_model=str(model_file), eval_episodes=0, cuda=False))
    with pytest.raises(ConfigError, match="--seed must be in"):
        script.evaluate_model(script.Args(evaluate_model=str(model_file), seed=-1, cuda=False))
    saved = torch.load(model_file, weights_only=True)
    saved["actor"]["fc1.weight"] = saved["actor"]["fc1.weight"][:, :-1]  # a layout this version does not have
    saved["args"]["a_flag_of_another_version"] = 1
    other = tmp_path / "other_version.cleanrl_model"
    torch.save(saved, other)
    with pytest.raises(ConfigError, match="does not fit the networks of this .* another version") as error:
        script.evaluate_model(script.Args(evaluate_model=str(other), eval_episodes=1, cuda=False))
    assert "\n" not in str(error.value)


def test_evaluate_model_refuses_flags_that_would_do_nothing_and_the_old_spelling(script, tmp_path):
    """The one rule of the four scripts (td3_bc_alh.py's is tested with it): beside --evaluate-model only the flags
    the evaluation reads may be given; the old --evaluate-checkpoint points to the new name."""
    script.main(tiny_args(script, tmp_path, save_model=True))
    model_file = str(next(run_dir_of(tmp_path).glob("*.cleanrl_model")))
    with pytest.raises(ConfigError, match=r"^--evaluate-model takes the model's flags from its file, so --no-detach, "
                                          r"--batch-size cannot apply; drop them\.$"):
        script.evaluate_model(script.Args(evaluate_model=model_file, batch_size=3, detach=False, cuda=False))
    returns = script.evaluate_model(script.Args(evaluate_model=model_file, eval_episodes=1, seed=5, cuda=False,
                                                torch_threads=1, progress=False, adaptation=False))
    assert len(returns) == 1
    with pytest.raises(ConfigError, match=r"^--evaluate-checkpoint is now --evaluate-model \(it takes a model file"):
        parse_command_line(script.Args, name_of(script), ["--evaluate-checkpoint", model_file])


@pytest.mark.parametrize("umask", [0o022, 0o002])
def test_written_files_get_an_ordinary_files_mode(tmp_path, umask):
    old = os.umask(umask)
    try:
        save_atomically(b"bytes", str(tmp_path / "a.csv"))
        save_atomically({"w": torch.zeros(2)}, str(tmp_path / "b.pt"))
    finally:
        os.umask(old)
    for name in ("a.csv", "b.pt"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask, name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.pt"]  # no temporary file left


def test_run_outputs_are_readable_by_others_under_the_usual_umask(td3, tmp_path):
    old = os.umask(0o022)
    try:
        td3.main(tiny_args(td3, tmp_path, save_model=True, checkpoint_frequency=300, save_eval_states=True))
    finally:
        os.umask(old)
    run = run_dir_of(tmp_path)
    for path in [run / "eval.csv", run / "checkpoint.pt", run / "eval_states.npz", *run.glob("*.cleanrl_model")]:
        assert path.stat().st_mode & 0o777 == 0o644, path.name
    np.testing.assert_equal(len(list(run.glob(".tmp-*"))), 0)


def test_help_texts_say_what_the_flags_do():
    """Help texts copied from CleanRL said the opposite of what the flags do ("if toggled, deterministic=False")."""
    for name in ONLINE_SCRIPTS:
        text = (ROOT / "cleanrl_alh" / f"{name}.py").read_text()
        assert "if toggled, `torch.backends.cudnn.deterministic=False`" not in text, name
        assert "if toggled, cuda will be enabled by default" not in text, name
    help_text = subprocess.run([sys.executable, str(ROOT / "cleanrl_alh" / "td3_alh.py"), "--help"],
                               capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "400"}).stdout
    assert "--resume" in help_text and "the checkpoint's flags" in help_text
    assert "cuDNN" in help_text
