"""The MuJoCo grid (paper Sec. 4.3, 4.4, App. B): its agent variants, the flags of each, its presets, and the
(folder, argv, config) of every run; experiments/sweep.py runs it."""

from __future__ import annotations

from experiments.shared.grids import ABLATIONS, run_flags, seed_flags
from experiments.shared.runner import ROOT

MODES = {"plain": ["--no-hypothesis"], "alh-g": [], "alh-a": ["--adaptive"]}
for _base in ("alh-g", "alh-a"):
    for _ablation in ABLATIONS:
        MODES[f"{_base}-no-{_ablation}"] = [*MODES[_base], f"--no-{_ablation}"]
VARIANTS = {f"{agent}-{mode}": (agent, flags) for agent in ("td3", "ddpg", "sac") for mode, flags in MODES.items()}
# The input controls of the HalfCheetah grid (docs/mujoco.md): TD3 and ALH-a on standardised observations, M reading
# raw or standardised states, and plain TD3 given ALH's input width with a constant hypothesis.
INPUT_VARIANTS = {"td3-plain-norm": ["--no-hypothesis", "--normalize-obs"],
                  "td3-alh-a-norm-m-raw": ["--adaptive", "--normalize-obs", "--hypothesis-input-scale", "raw"],
                  "td3-alh-a-norm": ["--adaptive", "--normalize-obs"],
                  "td3-plain-constant-h": ["--no-hypothesis", "--stand-in-hypothesis", "constant"]}
PAPER_VARIANTS = [v for v, (agent, _) in VARIANTS.items() if agent in ("td3", "ddpg")]  # the controls are not
VARIANTS.update({variant: ("td3", flags) for variant, flags in INPUT_VARIANTS.items()})
PAPER_ENVS = ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4", "Humanoid-v4", "Reacher-v4",
              "InvertedDoublePendulum-v4", "InvertedPendulum-v4"]
ONLINE_PRESETS = {
    "small": dict(envs=["Hopper-v4", "HalfCheetah-v4"], variants=["td3-plain", "td3-alh-g", "td3-alh-a"],
                  seeds=2, total_timesteps=15_000, learning_starts=5_000, eval_frequency=2_500, eval_episodes=5,
                  truncation_as_terminal=False),
    "halfcheetah-150k": dict(envs=["HalfCheetah-v4"], variants=["td3-plain", "td3-alh-g", "td3-alh-a"], seeds=5,
                             total_timesteps=150_000, learning_starts=25_000, eval_frequency=5_000, eval_episodes=10,
                             truncation_as_terminal=True),
    "halfcheetah-150k-norm": dict(envs=["HalfCheetah-v4"], variants=["td3-plain", "td3-alh-a", *INPUT_VARIANTS],
                                  seeds=10, total_timesteps=150_000, learning_starts=25_000, eval_frequency=5_000,
                                  eval_episodes=10, truncation_as_terminal=True),
    "hopper-200k": dict(envs=["Hopper-v4"], variants=["td3-plain", "td3-alh-g", "td3-alh-a"], seeds=5,
                        total_timesteps=200_000, learning_starts=25_000, eval_frequency=5_000, eval_episodes=10,
                        truncation_as_terminal=True),
    "sac-halfcheetah-50k": dict(envs=["HalfCheetah-v4"], variants=["sac-plain", "sac-alh-a"], seeds=3,
                                total_timesteps=50_000, learning_starts=5_000, eval_frequency=5_000, eval_episodes=10,
                                truncation_as_terminal=False),
    "paper": dict(envs=PAPER_ENVS, variants=PAPER_VARIANTS, seeds=10, total_timesteps=1_000_000,
                  learning_starts=25_000, eval_frequency=5_000, eval_episodes=10, truncation_as_terminal=True),
}


def build_jobs(opts) -> list:
    """(folder, argv, config) of every online run; the small preset's argv is unchanged from earlier sweeps, so
    their finished runs are still recognised."""
    jobs = []
    time_limit = ["--truncation-as-terminal"] if getattr(opts, "truncation_as_terminal", False) else []
    # seed by seed (every task and variant of seed 1, then of seed 2, ...): an interrupted grid has balanced seeds
    for seed in range(opts.first_seed, opts.first_seed + opts.seeds):
        for env_id in opts.envs:
            for variant in opts.variants:
                agent, flags = VARIANTS[variant]
                argv = [str(ROOT / "cleanrl_alh" / f"{agent}_alh.py"), "--env-id", env_id, *flags, *time_limit,
                        *seed_flags(opts, seed), "--learning-starts", str(opts.learning_starts),
                        *run_flags(opts, variant)]
                config = {"env_id": env_id, "variant": variant, "seed": seed, "argv": argv[1:]}
                jobs.append((opts.results / f"{env_id}__{variant}__seed{seed}", argv, config))
    return jobs
