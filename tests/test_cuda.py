"""The GPU path of every agent script: a tiny budget trained on CUDA with every parameter, buffer, optimiser
state and replay tensor there, the saved model evaluated on GPU and on CPU, and a resumed run whose
evaluations match the uninterrupted one. Marked ``cuda`` and skipped without a CUDA device: run them with
``pytest -m cuda`` (benchmarks/gpu_check.sh does)."""

import importlib
import warnings

import minari
import numpy as np
import pytest
import torch
import tyro

from tests.conftest import ROOT, run_dir_of
from tests.test_td3_bc_alh import DATASET, REF, SMALL_HYPOTHESIS, buffers, random_hopper_episodes
from tests.test_td3_bc_alh import TINY as BC_TINY

pytestmark = [pytest.mark.cuda, pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]

ONLINE = [name for name in ("td3_alh", "ddpg_alh", "sac_alh") if (ROOT / "cleanrl_alh" / f"{name}.py").exists()]
VARIANTS = {"plain": {"hypothesis": False}, "alh-a": {"adaptive": True}, "no-detach": {"detach": False}}
TINY = dict(env_id="MultiNormEnv-v0", total_timesteps=300, learning_starts=100, batch_size=32, buffer_size=1000,
            hypothesis_hidden_dim=16, eval_frequency=100, eval_episodes=2, log_frequency=50, progress=False,
            save_model=True, cuda=True, torch_threads=1)
# Evaluation returns of a resumed run against the uninterrupted one: equal up to the GPU's floating point.
RESUME_TOL = dict(rtol=1e-3, atol=1e-3)


class RecordingAdam(torch.optim.Adam):
    """torch.optim.Adam that remembers itself: every trainable tensor of the scripts has one."""

    made: list[torch.optim.Adam] = []

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        RecordingAdam.made.append(self)


@pytest.fixture
def adams(monkeypatch):
    RecordingAdam.made = []
    monkeypatch.setattr(torch.optim, "Adam", RecordingAdam)
    return RecordingAdam.made


def tensors(tree, prefix=""):
    if isinstance(tree, torch.Tensor):
        yield prefix, tree
    elif isinstance(tree, dict):
        for key, value in tree.items():
            yield from tensors(value, f"{prefix}/{key}")
    elif isinstance(tree, list | tuple):
        for i, value in enumerate(tree):
            yield from tensors(value, f"{prefix}/{i}")


def assert_on_cuda(named, what):
    named = list(named)
    assert named, f"{what}: no tensors found"
    off = [f"{name} ({t.device})" for name, t in named if t.device.type != "cuda"]
    assert not off, f"{what} off the GPU: {off}"


def assert_trained_on_cuda(adams, model_file):
    assert adams, "no optimiser was built"
    for i, optimizer in enumerate(adams):
        assert_on_cuda(((f"param {j}", p) for g in optimizer.param_groups for j, p in enumerate(g["params"])),
                       f"optimiser {i} parameters")
        assert_on_cuda(tensors(optimizer.state_dict()["state"]), f"optimiser {i} state")
    # parameters and buffers of every saved network (module state dicts), with its device kept by torch.load
    saved = torch.load(model_file, weights_only=True)
    networks = {key: value for key, value in saved.items() if isinstance(value, dict) and key != "args"}
    assert {"actor", "hypothesis_model"} & set(networks)
    assert_on_cuda(tensors(networks), f"networks of {model_file.name}")


def eval_returns(run_dir):
    lines = (run_dir / "eval.csv").read_text().splitlines()[1:]
    return np.array([[float(v) for v in line.split(",")] for line in lines])


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("name", ONLINE)
def test_online_script_trains_on_the_gpu_with_every_tensor_there(name, variant, tmp_path, monkeypatch, adams):
    script = importlib.import_module(f"cleanrl_alh.{name}")
    sampled = []
    sample = script.ReplayBuffer.sample

    def spy_sample(buffer, batch_size):
        batch = sample(buffer, batch_size)
        sampled.append({key: value.device.type for key, value in batch.items()})
        return batch

    monkeypatch.setattr(script.ReplayBuffer, "sample", spy_sample)
    rows = script.main(script.Args(**TINY, runs_dir=str(tmp_path), **VARIANTS[variant]))
    assert [r["step"] for r in rows] == [100, 200, 300] and np.isfinite([r["returns"] for r in rows]).all()
    assert len(sampled) == 200 and all(set(devices.values()) == {"cuda"} for devices in sampled)
    model_file = next(run_dir_of(tmp_path).glob("*.cleanrl_model"))
    assert_trained_on_cuda(adams, model_file)
    for cuda in (True, False):  # the GPU's model file evaluates on the GPU and on a CPU
        returns = script.evaluate_model(script.Args(evaluate_model=str(model_file), eval_episodes=1,
                                                         cuda=cuda))
        assert len(returns) == 1 and np.isfinite(returns).all()


@pytest.mark.parametrize("name", ONLINE)
def test_online_resume_on_the_gpu_matches_the_uninterrupted_run(name, tmp_path):
    script = importlib.import_module(f"cleanrl_alh.{name}")
    common = dict(TINY, adaptive=True, total_timesteps=400, learning_starts=150, save_model=False)
    script.main(script.Args(**common, runs_dir=str(tmp_path / "full")))
    script.main(script.Args(**{**common, "total_timesteps": 250}, checkpoint_frequency=250,
                            runs_dir=str(tmp_path / "half")))
    half = run_dir_of(tmp_path / "half")
    script.main(script.Args(**common, runs_dir=str(tmp_path / "half"), resume=str(half / "checkpoint.pt")))
    resumed, full = eval_returns(half), eval_returns(run_dir_of(tmp_path / "full"))
    assert resumed.shape == full.shape == (4, 3 + TINY["eval_episodes"])  # step, mean, std, returns
    np.testing.assert_allclose(resumed, full, **RESUME_TOL)


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    """A tiny Hopper dataset in Minari's format, made here (nothing can be downloaded)."""
    root = tmp_path_factory.mktemp("minari")
    env, episodes = random_hopper_episodes()
    with pytest.MonkeyPatch.context() as mp, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*(`eval_env` is set to None|env_spec is None)")
        mp.setenv("MINARI_DATASETS_PATH", str(root))
        minari.create_dataset_from_buffers(DATASET, buffers(episodes), env=env, eval_env=env.spec,
                                           ref_min_score=REF[0], ref_max_score=REF[1], algorithm_name="random",
                                           author="tests", author_email="tests@example.org", code_permalink="tests",
                                           description="tiny random Hopper episodes")
    return root


@pytest.fixture
def bc(minari_root, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(minari_root))
    return importlib.import_module("cleanrl_alh.td3_bc_alh")


def bc_args(bc, runs_dir, *flags):
    tiny = [flag for flag in BC_TINY if flag != "--no-cuda"]
    return tyro.cli(bc.Args, args=[*tiny, "--cuda", "--runs-dir", str(runs_dir), *flags])


@pytest.mark.parametrize("flags", [["--no-hypothesis"], SMALL_HYPOTHESIS, [*SMALL_HYPOTHESIS, "--no-detach"],
                                   ["--bc-only"]])
def test_offline_script_trains_on_the_gpu_with_every_tensor_there(bc, tmp_path, adams, flags):
    to_tensors, buffers_seen = bc.to_tensors, []

    def spy_to_tensors(*args, **kwargs):
        buffers_seen.append(to_tensors(*args, **kwargs))
        return buffers_seen[-1]

    bc.to_tensors = spy_to_tensors
    try:
        rows = bc.main(bc_args(bc, tmp_path, "--save-model", *flags))
    finally:
        bc.to_tensors = to_tensors
    assert [r["step"] for r in rows] == [20, 40]
    (dataset,) = buffers_seen
    assert_on_cuda(tensors(dataset), "the dataset buffer")
    model_file = next(run_dir_of(tmp_path).glob("*.cleanrl_model"))
    assert_trained_on_cuda(adams, model_file)
    for cuda in ("--cuda", "--no-cuda"):
        returns = bc.evaluate_model(tyro.cli(bc.Args, args=["--evaluate-model", str(model_file),
                                                                 "--eval-episodes", "1", cuda]))
        assert len(returns) == 1 and np.isfinite(returns).all()


def test_offline_resume_on_the_gpu_matches_the_uninterrupted_run(bc, tmp_path):
    flags = [*SMALL_HYPOTHESIS, "--checkpoint-frequency", "20"]
    bc.main(bc_args(bc, tmp_path / "full", *flags))
    bc.main(bc_args(bc, tmp_path / "half", *flags, "--total-timesteps", "20"))
    half = run_dir_of(tmp_path / "half")
    bc.main(bc_args(bc, tmp_path / "half", *flags, "--resume", str(half / "checkpoint.pt")))
    np.testing.assert_allclose(eval_returns(half), eval_returns(run_dir_of(tmp_path / "full")), **RESUME_TOL)
