import ast
import importlib
import os
import re
import shutil
import subprocess
import sys
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import envs  # noqa: F401  (registers MultiNormEnv-v0, which tests make directly, whatever test runs first)
from alh_wrappers import HypothesisModel

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("MUJOCO_GL", "egl")
# The test networks are tiny: one thread is faster, and two test processes never fight over OpenMP threads.
torch.set_num_threads(1)

# check_env warnings that cannot be avoided, each for a stated reason:
UNAVOIDABLE_CHECK_ENV_WARNINGS = [
    # docs/design.md#bounds-and-termination fixes MultiNormEnv's action space to [-6, 6]; gymnasium recommends [-1, 1].
    ".*symmetric and normalized space.*",
    # check_env is asked to check a wrapper, which is the point of the wrapper tests.
    ".*is different from the unwrapped version.*",
    # h_0 is a free parameter, so the hypothesis part of the observation is unbounded.
    ".*Box observation space (minimum|maximum) value is .*infinity.*",
]


def check_env_strict(env, allowed=(), **kwargs):
    """gymnasium's check_env with every warning an error, except the ones named in ``allowed``."""
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        for pattern in allowed:
            warnings.filterwarnings("ignore", message=pattern)
        check_env(env, **kwargs)


# Helpers for the agent scripts' run folders.
def run_dir_of(tmp_path):
    (run,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    return run


def scalars(run_dir):
    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def read_eval_csv(run_dir):
    return (run_dir / "eval.csv").read_text()


def episode_states(npz):
    """{key: states} of the episodes of an eval_states.npz, without their actions and h' norms."""
    return {k: npz[k] for k in npz.files if re.fullmatch(r"step\d+_episode\d+", k)}


class NaNRewardEnv(gym.Env):
    """Rewards NaN at every step: the agents must stop with a clear message."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), float("nan"), False, False, {}


@pytest.fixture(scope="session")
def td3():
    return importlib.import_module("cleanrl_alh.td3_alh")


ONLINE_SCRIPTS = ["td3_alh", "ddpg_alh", "sac_alh"]


@pytest.fixture(scope="module", params=ONLINE_SCRIPTS)
def script(request):
    """Each online agent script in turn, loaded as a module: for what the three must hold alike."""
    return importlib.import_module(f"cleanrl_alh.{request.param}")


def adam_steps(optimizer_state) -> set[int]:
    """The step counts in an Adam state dict (one value where every parameter took every step)."""
    return {int(s["step"]) for s in optimizer_state["state"].values()}


def spy_on_localized(script, monkeypatch) -> list:
    """A list that records how an agent script asks the plug-in for h', as (detach, localization) per call."""
    localized, original = [], HypothesisModel.localized

    def spy(self, s, a, r, mini_batch_size, indices=None, detach=True, localization=True):
        localized.append((detach, localization))
        return original(self, s, a, r, mini_batch_size, indices, detach, localization)

    monkeypatch.setattr(HypothesisModel, "localized", spy)
    return localized


def spy_on_plugin(script, monkeypatch) -> tuple[list, list]:
    """Lists that record which envs an online agent script builds, as (with a hypothesis model, adaptive), training's
    first and then one per evaluation, and how it asks the plug-in for h' (spy_on_localized)."""
    made, make_env = [], script.make_env

    def spy_make_env(env_id, seed, idx, capture_video, run_dir, inputs, model=None, adaptive=False, *rest):
        made.append((model is not None, adaptive))
        return make_env(env_id, seed, idx, capture_video, run_dir, inputs, model, adaptive, *rest)

    monkeypatch.setattr(script, "make_env", spy_make_env)
    return made, spy_on_localized(script, monkeypatch)


def field_docstrings(script: Path, class_name: str = "Args") -> dict[str, str]:
    """Each dataclass field's docstring, read from the script's source as tyro reads it (and from the plumbing's
    RunArgs, OnlineRunArgs and HypothesisArgs, for the fields a script's Args takes from them)."""
    tree = ast.parse(script.read_text())
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == class_name]
    bases = {b.id for b in cls.bases if isinstance(b, ast.Name)}
    plumbing = ROOT / "cleanrl_alh" / "plumbing"
    docs = {}
    for base, module in [("RunArgs", "run_args"), ("HypothesisArgs", "hypotheses"), ("OnlineRunArgs", "run_args")]:
        if base in bases:
            docs.update(field_docstrings(plumbing / f"{module}.py", base))
    for node, nxt in zip(cls.body, cls.body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


class CommandLine:
    """Runs an agent script, copied alone into a folder of its own (as a user copies it into their
    research), in a background thread, so that a test module's command lines run while its other tests do."""

    def __init__(self, folder: Path, script: Path):
        self.folder = folder
        self.script = folder / "copied" / script.name
        self.script.parent.mkdir()
        shutil.copy(script, self.script)
        self.executor = ThreadPoolExecutor(max_workers=1)
        self.futures = {}

    def _run(self, flags):
        env = {**os.environ, "COLUMNS": "400"}
        return subprocess.run([sys.executable, str(self.script), *flags], cwd=self.folder, env=env,
                              capture_output=True, text=True, timeout=300)

    def submit(self, name, *flags):
        self.futures[name] = self.executor.submit(self._run, flags)

    def result(self, name):
        return self.futures[name].result()


def make_model(**kwargs):
    """A small HypothesisModel (3-D states, 2-D actions) with fixed initial weights."""
    torch.manual_seed(0)
    return HypothesisModel(obs_dim=3, action_dim=2, hypothesis_dim=8, hidden_dim=16, **kwargs)


def batch(n=64, seed=1):
    """n tuples (s, a, r) for make_model's shapes, with r a fixed relation that phi can learn."""
    g = torch.Generator().manual_seed(seed)
    s, a = torch.rand(n, 3, generator=g), torch.rand(n, 2, generator=g) * 2 - 1
    r = (s[:, 0] - a[:, 1]).sin()
    return s, a, r
