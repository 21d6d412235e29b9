"""How far bfloat16 autocast moves the hypothesis model's localized hypotheses, against how far they lie apart.

    python benchmarks/bf16_error.py [--weak-steps 500] [--seed 0]

The case study's localized h of a replay batch lie within an rms 2e-4 of one vector (docs/case_study.md), below
bf16's precision (8 bits of mantissa: a relative step of 2^-8 = 0.004). For a bf16 option to leave what the
agents learn alone, M's bf16 error must be well below that spread. For each task's shapes (MultiNormEnv as the case
study runs it: raw states, M and phi 64 wide, B = 512, B_mini = 128; HalfCheetah-v4: M and phi 256 wide, B = 256,
B_mini = 128) this trains a HypothesisModel for --weak-steps weak-model steps on transitions of uniform random
actions, then prints, for one replay batch and one index draw, the rms distance of the fp32 localized h to their
mean (the spread) and the rms distance of the same h computed under torch.autocast(bfloat16) to the fp32 ones (the
error), and their ratio. One torch thread; the CPU's model and whether it has bf16 arithmetic are printed too.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import envs  # noqa: F401  (registers MultiNormEnv-v0)
from alh_wrappers import HypothesisModel

# task -> (env id, M and phi width, B, B_mini): the shapes the project's runs use
TASKS = {"case study": ("MultiNormEnv-v0", 64, 512, 128), "HalfCheetah-v4": ("HalfCheetah-v4", 256, 256, 128)}


def cpu_name_and_bf16() -> tuple[str, bool]:
    """The CPU's model name and whether it multiplies bf16 natively (avx512_bf16 or amx_bf16), from /proc/cpuinfo."""
    info = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    name = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")),
                platform.processor() or "unknown CPU")
    flags = next((line.split(":", 1)[1].split() for line in info.splitlines() if line.startswith("flags")), [])
    return name, bool({"avx512_bf16", "amx_bf16"} & set(flags))


def random_transitions(env_id: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(states, actions, rewards) of ``n`` steps of uniform random actions, the env reset at each episode's end."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    states, actions, rewards = [], [], []
    for _ in range(n):
        action = env.action_space.sample()
        states.append(obs)
        actions.append(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(reward)
        if terminated or truncated:
            obs, _ = env.reset()
    return (np.array(states, dtype=np.float32), np.array(actions, dtype=np.float32),
            np.array(rewards, dtype=np.float32))


def spread_and_error(task: str, weak_steps: int, seed: int) -> tuple[float, float]:
    """(rms spread of the fp32 localized h of one batch, rms bf16 error of the same h) for ``task``."""
    env_id, width, batch, mini = TASKS[task]
    torch.manual_seed(seed)
    s, a, r = random_transitions(env_id, 20_000, seed)
    space = gym.make(env_id)
    model = HypothesisModel(space.observation_space.shape[0], space.action_space.shape[0], hidden_dim=width)
    rng = np.random.default_rng(seed)
    for _ in range(weak_steps):
        rows = rng.integers(len(s), size=batch)
        model.weak_model_update(s[rows], a[rows], r[rows])
    rows = rng.integers(len(s), size=batch)
    indices = model.localization_indices(batch, mini)
    with torch.no_grad():
        h32 = model.localized(s[rows], a[rows], r[rows], mini, indices)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            h16 = model.localized(s[rows], a[rows], r[rows], mini, indices).float()
    spread = (h32 - h32.mean(dim=0)).norm(dim=1).pow(2).mean().sqrt()
    error = (h16 - h32).norm(dim=1).pow(2).mean().sqrt()
    return float(spread), float(error)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python benchmarks/bf16_error.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weak-steps", type=int, default=500, help="weak-model steps before the measurement")
    parser.add_argument("--seed", type=int, default=0)
    opts = parser.parse_args(argv)
    if opts.weak_steps < 0:
        parser.error("--weak-steps must be non-negative")
    torch.set_num_threads(1)
    name, native = cpu_name_and_bf16()
    print(f"{name}; bf16 arithmetic: {'yes' if native else 'no (emulated, slower)'}; torch {torch.__version__}")
    print("| task | weak-model steps | rms spread of localized h | rms bf16 error | error / spread |")
    print("|---|---|---|---|---|")
    for task in TASKS:
        spread, error = spread_and_error(task, opts.weak_steps, opts.seed)
        print(f"| {task} | {opts.weak_steps} | {spread:.2e} | {error:.2e} | {error / spread:.2f} |")


if __name__ == "__main__":
    main()
