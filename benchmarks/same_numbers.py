"""Whether two checkouts compute the same numbers: every agent script at a tiny budget, in this checkout and in
another one, compared bit for bit (each evaluation's returns, and every tensor of the saved model file).

    python benchmarks/same_numbers.py --against HEAD~1        # a git revision, checked out in a temporary worktree
    python benchmarks/same_numbers.py --against-path /tmp/old # an existing checkout
    python benchmarks/same_numbers.py --against HEAD~1 --only td3_alh sac_alh

A change that only moves code must pass this on one machine. value_curves.npz and eval_states.npz, where a run
writes them, are compared too. Each run is its own process started in the checkout
it tests, with that checkout first on PYTHONPATH, so each imports its own alh_wrappers, envs and run plumbing.
Runs: td3_alh.py (plain, ALH-g, ALH-a, ALH-a with --scale-bounded-obs, ALH-g with --authors-rollout and value
curves, ALH-a with --normalize-obs and M raw, plain with each stand-in h: zero, constant (also with value curves and
evaluation states), start-only, bias-step), ddpg_alh.py and sac_alh.py (plain, ALH-a, ALH-a with --normalize-obs),
on MultiNormEnv-v0 and Hopper-v4, 600 steps with 300 warm-up steps; td3_bc_alh.py (ALH+BC, TD3+BC) for 200
gradient steps on a small Minari dataset of random Hopper-v4 episodes made
here. Model-file entries that hold no number of the run (its name, the flags) are compared on the flags both
versions have; both files are read in this checkout's current layout (the loader's, which reads the older ones).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from cleanrl_alh.plumbing.model_files import current_layout

ROOT = Path(__file__).resolve().parents[1]
ONLINE = ["--total-timesteps", "600", "--learning-starts", "300", "--batch-size", "64", "--eval-frequency", "300",
          "--eval-episodes", "2", "--hidden-dim", "32", "--hypothesis-hidden-dim", "32", "--save-model",
          "--no-cuda", "--torch-threads", "1", "--no-progress", "--seed", "3"]
OFFLINE = ["--total-timesteps", "200", "--batch-size", "64", "--eval-frequency", "100", "--eval-episodes", "2",
           "--hidden-dim", "32", "--hypothesis-hidden-dim", "32", "--save-model", "--no-cuda", "--torch-threads", "1",
           "--no-progress", "--seed", "3", "--dataset-id", "same-numbers/hopper/random-v0"]
VARIANTS = {"td3_alh": {"plain": ["--no-hypothesis"], "alh-g": [], "alh-a": ["--adaptive"],
                        "alh-a-scaled": ["--adaptive", "--scale-bounded-obs"],
                        "alh-g-authors": ["--authors-rollout", "--save-value-curves"],
                        "alh-a-norm-m-raw": ["--adaptive", "--normalize-obs", "--hypothesis-input-scale", "raw"],
                        "constant-h": ["--no-hypothesis", "--stand-in-hypothesis", "constant"],
                        "constant-h-curves": ["--no-hypothesis", "--stand-in-hypothesis", "constant",
                                              "--save-value-curves", "--save-eval-states"],
                        **{f"{kind}-h": ["--no-hypothesis", "--stand-in-hypothesis", kind]
                           for kind in ("zero", "start-only", "bias-step")}},
            "ddpg_alh": {"plain": ["--no-hypothesis"], "alh-a": ["--adaptive"],
                         "alh-a-norm": ["--adaptive", "--normalize-obs"]},
            "sac_alh": {"plain": ["--no-hypothesis"], "alh-a": ["--adaptive"],
                        "alh-a-norm": ["--adaptive", "--normalize-obs"]},
            "td3_bc_alh": {"alh-bc": [], "td3-bc": ["--no-hypothesis"]}}
ENVS = ["MultiNormEnv-v0", "Hopper-v4"]
NOT_NUMBERS = {"run_name", "args", "script"}


def runs(only):
    """(name, script, flags) of every run."""
    out = []
    for script, variants in VARIANTS.items():
        if only and script not in only:
            continue
        for variant, flags in variants.items():
            if script == "td3_bc_alh":
                out.append((f"{script}__{variant}", script, [*OFFLINE, *flags]))
                continue
            for env_id in ENVS:
                if {"--scale-bounded-obs", "--save-value-curves"} & set(flags) and env_id != "MultiNormEnv-v0":
                    continue  # nothing to scale on MuJoCo, and value curves are MultiNormEnv's
                out.append((f"{script}__{variant}__{env_id}", script, ["--env-id", env_id, *ONLINE, *flags]))
    return out


def make_dataset(root: Path) -> None:
    """A Minari dataset of 30 random Hopper-v4 episodes of at most 50 steps, under ``root``."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    env = gym.make("Hopper-v4", max_episode_steps=50)
    env.action_space.seed(0)
    episodes = []
    for seed in range(30):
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
        episodes.append(EpisodeBuffer(id=seed, **{k: np.asarray(v) for k, v in ep.items()}))
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    minari.create_dataset_from_buffers("same-numbers/hopper/random-v0", episodes, env=env, eval_env=env.spec,
                                       algorithm_name="random", author="same_numbers.py",
                                       author_email="none@example.org", code_permalink="benchmarks/same_numbers.py",
                                       description="random Hopper-v4 episodes")


def run_all(checkout: Path, out: Path, todo, datasets: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(checkout), "MINARI_DATASETS_PATH": str(datasets)}
    for name, script, flags in todo:
        folder = out / name
        command = [sys.executable, str(checkout / "cleanrl_alh" / f"{script}.py"), *flags, "--runs-dir", str(folder)]
        done = subprocess.run(command, cwd=checkout, env=env, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{name} failed in {checkout}:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")


def compare(value_a, value_b, where: str) -> list[str]:
    """Where two loaded model files differ, bit for bit."""
    if isinstance(value_a, torch.Tensor) or isinstance(value_b, torch.Tensor):
        same = (isinstance(value_a, torch.Tensor) and isinstance(value_b, torch.Tensor)
                and value_a.shape == value_b.shape and value_a.dtype == value_b.dtype and torch.equal(value_a, value_b))
        return [] if same else [where]
    if isinstance(value_a, dict) and isinstance(value_b, dict):
        if set(value_a) != set(value_b):
            return [f"{where}: keys {sorted(set(value_a) ^ set(value_b), key=str)}"]
        return [d for k in value_a for d in compare(value_a[k], value_b[k], f"{where}.{k}")]
    if isinstance(value_a, list | tuple) and isinstance(value_b, list | tuple):
        if len(value_a) != len(value_b):
            return [f"{where}: lengths {len(value_a)} and {len(value_b)}"]
        pairs = enumerate(zip(value_a, value_b, strict=True))
        return [d for i, (x, y) in pairs for d in compare(x, y, f"{where}[{i}]")]
    return [] if value_a == value_b else [f"{where}: {value_a!r} and {value_b!r}"]


def parameters_only(saved: dict) -> dict:
    """A model file in the current layout (``plumbing.model_files.current_layout``: a stand-in h kept inside the
    networks becomes the file's hypothesis source and last h'), with the hypothesis model's parameters alone: files
    written before HypothesisModel.state_dict kept torch's contract nest them under "parameters", beside the
    optimisers' states, which no evaluation reads."""
    saved = current_layout(saved)
    model = saved.get("hypothesis_model")
    return {**saved, "hypothesis_model": model["parameters"]} if isinstance(model, dict) and "parameters" in model \
        else saved


def npz_differences(path_a: Path, path_b: Path) -> list[str]:
    """Where two .npz files of a run differ, bit for bit, on the arrays both hold (a file in one run only counts;
    eval_states.npz records the h' norms of every run that acts on an h, so a stand-in h's are new)."""
    if not (path_a.is_file() or path_b.is_file()):
        return []
    if not (path_a.is_file() and path_b.is_file()):
        return [f"{path_a.name} in one only"]
    with np.load(path_a) as a, np.load(path_b) as b:
        return [f"{path_a.name}: {key}" for key in sorted(set(a.files) & set(b.files))
                if not (a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key]))]


def differences(folder_a: Path, folder_b: Path) -> list[str]:
    (run_a,), (run_b,) = ([p for p in f.iterdir() if p.is_dir()] for f in (folder_a, folder_b))
    diffs = [] if (run_a / "eval.csv").read_bytes() == (run_b / "eval.csv").read_bytes() else ["eval.csv"]
    for name in ("value_curves.npz", "eval_states.npz"):
        diffs += npz_differences(run_a / name, run_b / name)
    (file_a,), (file_b,) = (list(r.glob("*.cleanrl_model")) for r in (run_a, run_b))
    saved_a, saved_b = (parameters_only(torch.load(f, map_location="cpu", weights_only=True)) for f in (file_a, file_b))
    for key in sorted(set(saved_a) | set(saved_b)):
        if key in NOT_NUMBERS:
            continue
        if key not in saved_a or key not in saved_b:
            diffs.append(f"model file: {key} in one only")
        else:
            diffs += compare(saved_a[key], saved_b[key], f"model file: {key}")
    args_a, args_b = saved_a["args"], saved_b["args"]
    diffs += [f"flag {k}: {args_a[k]!r} and {args_b[k]!r}" for k in sorted(set(args_a) & set(args_b))
              if k not in ("runs_dir",) and args_a[k] != args_b[k]]
    return diffs


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--against", help="a git revision of this repository to compare with")
    group.add_argument("--against-path", type=Path, help="another checkout to compare with")
    parser.add_argument("--only", nargs="+", choices=list(VARIANTS), help="these scripts only")
    opts = parser.parse_args(argv)
    todo = runs(opts.only)
    with tempfile.TemporaryDirectory(prefix="same-numbers-") as tmp:
        tmp = Path(tmp)
        other = opts.against_path
        if opts.against:
            other = tmp / "other"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(other), opts.against],
                           check=True, capture_output=True)
        try:
            if any(script == "td3_bc_alh" for _, script, _ in todo):
                make_dataset(tmp / "datasets")
            for label, checkout in (("this", ROOT), ("other", other)):
                print(f"running {len(todo)} runs in {checkout}", flush=True)
                run_all(checkout, tmp / label, todo, tmp / "datasets")
            failed = 0
            for name, _, _ in todo:
                diffs = differences(tmp / "this" / name, tmp / "other" / name)
                failed += bool(diffs)
                print(f"{name}: {'identical' if not diffs else 'DIFFERENT: ' + '; '.join(diffs[:5])}")
            print(f"{len(todo) - failed} of {len(todo)} runs bit-identical against {opts.against or other}")
        finally:
            if opts.against:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(other)],
                               capture_output=True)
    raise SystemExit(1 if failed else 0)


if __name__ == "__main__":
    main()
