"""MuJoCo sweep (paper Sec. 4.3, 4.4, App. B): env ids x agent variants x seeds, each run one process
of td3_alh.py or ddpg_alh.py, on a local process pool or as Ray tasks.

    python experiments/sweep.py --preset small                       # this machine, under 90 min
    python experiments/sweep.py --preset paper --backend ray --address auto --results /shared/alh
    python experiments/aggregate.py --results experiments/results/sweep_small

Presets (every value can be overridden by its flag):
  small: Hopper-v4 and HalfCheetah-v4; td3-plain, td3-alh-g, td3-alh-a; 2 seeds; 15k steps with
         5k random warm-up steps; evaluation every 2500 steps over 5 episodes.
  paper: the eight tasks in their v4 versions; every TD3 and DDPG variant; 10 seeds; 1M steps,
         25k warm-up; evaluation every 5000 steps over 10 episodes.

Variants: {td3,ddpg}-plain, {td3,ddpg}-alh-g, {td3,ddpg}-alh-a, and the ablations
{td3,ddpg}-alh-{g,a}-no-{detach,localization,adaptation}. Each run lives in
<results>/<env>__<variant>__seed<k>/ (eval.csv at its top when done). A repeated command skips
finished runs and resumes unfinished ones from their last checkpoint (--checkpoint-frequency).
With Ray, every run is one task with --cpus-per-run CPUs (and --gpus-per-run GPUs); --results
must then be a folder that every node sees, and every node needs this repository at the same
path with the distribution installed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments import common  # noqa: E402
from experiments.common import ROOT, run_all, run_dir_inside  # noqa: E402

MODES = {"plain": ["--no-hypothesis"], "alh-g": [], "alh-a": ["--adaptive"]}
for _base in ("alh-g", "alh-a"):
    for _ablation in ("detach", "localization", "adaptation"):
        MODES[f"{_base}-no-{_ablation}"] = [*MODES[_base], f"--no-{_ablation}"]
VARIANTS = {f"{agent}-{mode}": (agent, flags) for agent in ("td3", "ddpg") for mode, flags in MODES.items()}
PAPER_ENVS = ["HalfCheetah-v4", "Hopper-v4", "Walker2d-v4", "Ant-v4", "Humanoid-v4", "Reacher-v4",
              "InvertedDoublePendulum-v4", "InvertedPendulum-v4"]
PRESETS = {
    "small": dict(envs=["Hopper-v4", "HalfCheetah-v4"], variants=["td3-plain", "td3-alh-g", "td3-alh-a"],
                  seeds=2, total_timesteps=15_000, learning_starts=5_000, eval_frequency=2_500, eval_episodes=5),
    "paper": dict(envs=PAPER_ENVS, variants=list(VARIANTS), seeds=10, total_timesteps=1_000_000,
                  learning_starts=25_000, eval_frequency=5_000, eval_episodes=10),
}


def collect_results(folder: Path) -> None:
    """Keep the evaluation file at the top of the run folder, where aggregate.py reads it."""
    shutil.copy(run_dir_inside(folder) / "eval.csv", folder / "eval.csv")


def build_jobs(opts) -> list:
    jobs = []
    for env_id in opts.envs:
        for variant in opts.variants:
            agent, flags = VARIANTS[variant]
            for seed in range(1, opts.seeds + 1):
                argv = [str(ROOT / "cleanrl_alh" / f"{agent}_alh.py"), "--env-id", env_id, *flags,
                        "--seed", str(seed), "--total-timesteps", str(opts.total_timesteps),
                        "--learning-starts", str(opts.learning_starts), "--eval-frequency", str(opts.eval_frequency),
                        "--eval-episodes", str(opts.eval_episodes), "--torch-threads", str(opts.cpus_per_run),
                        "--checkpoint-frequency", str(opts.checkpoint_frequency), "--exp-name", variant,
                        "--no-progress"]
                if opts.gpus_per_run == 0:
                    argv.append("--no-cuda")
                config = {"env_id": env_id, "variant": variant, "seed": seed, "argv": argv[1:]}
                jobs.append((opts.results / f"{env_id}__{variant}__seed{seed}", argv, config))
    return jobs


def run_on_ray(jobs, opts) -> list:
    import cloudpickle
    import ray

    if not ray.is_initialized():
        # Ray starts its workers at niceness 15, which starves the training runs on a busy node.
        system_config = {"worker_niceness": 0} if opts.address is None else None
        ray.init(address=opts.address, runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}},
                 _system_config=system_config)
    cloudpickle.register_pickle_by_value(common)  # workers need no import path for the runner

    @ray.remote(num_cpus=opts.cpus_per_run, num_gpus=opts.gpus_per_run)
    def remote_run(job):
        return common.run_one(*job, finish=collect_results)

    todo = [job for job in jobs if not common.is_done(job[0], job[2])]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} runs already finished; submitting {len(todo)} Ray tasks",
          flush=True)
    pending = {remote_run.remote(job): job for job in todo}
    failed = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        folder, code = ray.get(ready[0])
        del pending[ready[0]]
        common.report(folder, code, len(todo) - len(pending), len(todo))
        if code != 0:
            failed.append(folder)
    return failed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=list(PRESETS), default="small")
    parser.add_argument("--envs", nargs="+", help="env ids (default: the preset's)")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), help="default: the preset's")
    parser.add_argument("--seeds", type=int)
    parser.add_argument("--total-timesteps", type=int)
    parser.add_argument("--learning-starts", type=int)
    parser.add_argument("--eval-frequency", type=int)
    parser.add_argument("--eval-episodes", type=int)
    parser.add_argument("--checkpoint-frequency", type=int, default=5000,
                        help="steps between checkpoints that an interrupted sweep resumes from")
    parser.add_argument("--results", type=Path, help="default: experiments/results/sweep_<preset>")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--jobs", type=int, default=os.cpu_count(), help="local backend: runs in parallel")
    parser.add_argument("--address", default=None, help="ray backend: address of an existing cluster ('auto')")
    parser.add_argument("--cpus-per-run", type=int, default=1, help="CPUs (and torch threads) per run")
    parser.add_argument("--gpus-per-run", type=float, default=0.0, help="ray backend: GPU fraction per run")
    opts = parser.parse_args(argv)
    for key, value in PRESETS[opts.preset].items():
        if getattr(opts, key) is None:
            setattr(opts, key, value)
    opts.results = opts.results or ROOT / "experiments" / "results" / f"sweep_{opts.preset}"
    for name in ("seeds", "total_timesteps", "eval_frequency", "eval_episodes", "jobs", "cpus_per_run",
                 "checkpoint_frequency"):
        if getattr(opts, name) <= 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    unknown = [v for v in opts.variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    print(f"sweep: {len(opts.envs)} envs x {len(opts.variants)} variants x {opts.seeds} seeds, "
          f"{opts.total_timesteps} steps ({opts.learning_starts} warm-up), evaluation every {opts.eval_frequency} "
          f"steps over {opts.eval_episodes} episodes, backend {opts.backend}, results in {opts.results}", flush=True)
    jobs = build_jobs(opts)
    if opts.backend == "ray":
        failed = run_on_ray(jobs, opts)
    else:
        failed = run_all(jobs, opts.jobs, finish=collect_results)
    if failed:
        raise SystemExit(f"sweep.py: error: {len(failed)} runs failed: " + ", ".join(f.name for f in failed))
    print(f"done; aggregate with: python experiments/aggregate.py --results {opts.results}")


if __name__ == "__main__":
    main()
