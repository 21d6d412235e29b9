"""What the MuJoCo grid and the offline grid share (both run by experiments/sweep.py): the three ablations, and the
flags that every run of either gets after its variant's or method's own."""

from __future__ import annotations

ABLATIONS = ("detach", "localization", "adaptation")
ABLATION_SETTINGS = tuple(f"no-{a}" for a in ABLATIONS)  # an ablation's name in the variants and the reports


def seed_flags(opts, seed: int) -> list[str]:
    """The seed and the budget, first after the method flags in every script's argv."""
    return ["--seed", str(seed), "--total-timesteps", str(opts.total_timesteps)]


def run_flags(opts, name: str) -> list[str]:
    """Evaluation, threads, checkpoints and device: the same flags for every script of both grids."""
    flags = ["--eval-frequency", str(opts.eval_frequency), "--eval-episodes", str(opts.eval_episodes),
             "--torch-threads", str(opts.cpus_per_run), "--checkpoint-frequency", str(opts.checkpoint_frequency),
             "--exp-name", name, "--no-progress"]
    return [*flags, "--no-cuda"] if opts.gpus_per_run == 0 else flags
