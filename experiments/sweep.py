"""MuJoCo sweep (paper Sec. 4.3, 4.4, App. B) and offline grid (App. C): env ids (or dataset ids) x agent
variants x seeds, each run one process of td3_alh.py, ddpg_alh.py, sac_alh.py or td3_bc_alh.py, on a local
process pool or as Ray tasks. The grids are experiments/mujoco/grid.py's and experiments/offline/grid.py's; this
module is their one command line.

    python -m experiments.sweep --preset small                       # this machine, under 90 min
    python -m experiments.sweep --preset paper --backend ray --address auto --results /shared/alh
    python -m experiments.aggregate --results experiments/results/sweep_small
    python -m experiments.sweep --preset offline-small               # ALH+BC, ALH, TD3+BC, BC on alh-small hopper
    python -m experiments.sweep --preset offline-paper --backend ray --address auto --results /shared/alh-offline
    python -m experiments.aggregate --results experiments/results/sweep_offline-small   # Tables 3, 4

Online presets (every value can be overridden by its flag):
  small: Hopper-v4 and HalfCheetah-v4; td3-plain, td3-alh-g, td3-alh-a; 2 seeds; 15k steps with
         5k random warm-up steps; evaluation every 2500 steps over 5 episodes. Time limits are
         handled correctly: the agents bootstrap through truncation (the scripts' default).
  halfcheetah-150k: HalfCheetah-v4 in the paper preset's settings; td3-plain, td3-alh-g, td3-alh-a; 5 seeds;
         150k steps (where the authors' runs already separate ALH from TD3; about 3.5 h on a 2-core machine at
         two runs at a time, docs/mujoco.md).
  halfcheetah-150k-norm: halfcheetah-150k's settings, 10 seeds, six arms: td3-plain and td3-alh-a on raw
         observations, td3-plain-norm, td3-alh-a-norm-m-raw and td3-alh-a-norm with --normalize-obs (M reading raw
         or standardised states), td3-plain-constant-h (plain TD3 given ALH's input width, a constant h).
  hopper-200k: the same on Hopper-v4 to 200k steps (the authors' Hopper runs separate ALH from TD3 at 150k
         and 200k); about 12 CPU-hours (6 hours on a 2-core machine at two runs at a time).
  sac-halfcheetah-50k: HalfCheetah-v4; sac-plain and sac-alh-a; 3 seeds; 50k steps with SAC's own 5k random
         warm-up steps; evaluation every 5000 steps over 10 episodes; bootstrapping through truncation (SAC's
         and the scripts' default).
  paper: the eight tasks in their v4 versions; every TD3 and DDPG variant; 10 seeds; 1M steps,
         25k warm-up; evaluation every 5000 steps over 10 episodes; --truncation-as-terminal, the
         authors' time-limit setting (their gym v3 code stored `done_bool = float(done)`, so a
         time-limit truncation counted as terminal), to reproduce their numbers.
         (--no-truncation-as-terminal gives the correct bootstrapping instead.)

Offline presets (App. C; datasets made by experiments/offline/make_datasets.py or Minari's own):
  offline-small: alh-small/hopper/{random,medium,medium-replay}-v0; alh-bc, alh, td3-bc, bc;
         3 seeds; 10k gradient steps; evaluation every 1000 steps over 5 episodes; checkpoints
         every 5000 steps. --ablations adds the three ablations of ALH+BC and of ALH on every dataset.
  offline-paper: the 15 D4RL MuJoCo datasets {halfcheetah,hopper,walker2d}/{random,medium,
         medium-replay,medium-expert,expert}-v0 under the namespace alh-d4rl (make_datasets.py
         --preset d4rl); the four methods, plus the three ablations of ALH+BC and of ALH on the
         halfcheetah datasets (Table 4); 5 seeds, as the TD3+BC paper (the ALH paper reports one trial evaluated with
         5 seeds); 1M gradient steps, evaluation every 5000 steps over 10 episodes; checkpoints
         every 50k steps.
  --namespace NS replaces the namespace (first part) of every dataset id, and prefixes ids given as
  env/name-vN. Minari's own `mujoco` namespace has only simple, medium and expert datasets, e.g.
      --preset offline-paper --namespace mujoco --datasets {halfcheetah,hopper,walker2d}/{simple,medium,expert}-v0

Online variants: {td3,ddpg,sac}-plain, {td3,ddpg,sac}-alh-g, {td3,ddpg,sac}-alh-a, and the ablations
{td3,ddpg,sac}-alh-{g,a}-no-{detach,localization,adaptation} (sac: sac_alh.py, ALH on SAC; not in the
paper), and the input controls td3-plain-norm, td3-alh-a-norm-m-raw, td3-alh-a-norm and td3-plain-constant-h.
Each run lives in <results>/<env>__<variant>__seed<k>/ (eval.csv at its top when done).
Offline methods: alh-bc (ALH+BC), alh (no BC term), td3-bc (no hypothesis), bc (BC only) and the
ablations alh-bc-no-{detach,localization,adaptation} and alh-no-{...}. Each run lives in
<results>/<dataset id with '/' replaced by '.'>__<method>__seed<k>/.

A repeated command skips finished runs and resumes unfinished ones from their last checkpoint
(--checkpoint-frequency). With Ray, every run is one task with --cpus-per-run CPUs (and
--gpus-per-run GPUs); --results must then be a folder that every node sees, and every node needs
this repository at the same path with the distribution installed (and, offline, the datasets). A task
whose worker is lost (killed, out of memory) runs again, up to 3 times, and resumes the
run's last checkpoint; the lost run's training process dies with its worker.
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

from cleanrl_alh.plumbing.env_ids import env_spec
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.eval_csv import EVAL_CSV
from cleanrl_alh.plumbing.minari_datasets import missing_dataset
from cleanrl_alh.plumbing.obs_maps import OBS_NORMALIZATION
from experiments.mujoco.grid import ONLINE_PRESETS, VARIANTS, build_jobs
from experiments.offline.grid import (
    OFFLINE_ABLATIONS,
    OFFLINE_METHODS,
    OFFLINE_PRESETS,
    build_offline_jobs,
    with_namespace,
)
from experiments.shared import runner
from experiments.shared.outputs import check_output_folder
from experiments.shared.runner import ROOT, run_all, run_dir_inside

PRESETS = {**ONLINE_PRESETS, **OFFLINE_PRESETS}
# A Ray task whose worker dies (killed, out of memory, its node lost) runs again, resuming the run's checkpoint:
# Ray's default for tasks, stated so that it stays so.
RAY_TASK_RETRIES = 3
DEFAULT_CHECKPOINT_FREQUENCY = 5000  # online presets: what the flag defaulted to before the offline grid
ONLINE_ONLY = ("envs", "variants", "learning_starts", "truncation_as_terminal")
OFFLINE_ONLY = ("datasets", "methods", "ablations", "ablation_envs", "namespace")


def collect_results(folder: Path) -> None:
    """Keep the evaluation file at the top of the run folder, where aggregate.py reads it, and --normalize-obs's
    statistics beside it (the run's own input map, small enough to commit with its results)."""
    run = run_dir_inside(folder)
    shutil.copy(run / EVAL_CSV, folder / EVAL_CSV)
    if (run / OBS_NORMALIZATION).is_file():
        shutil.copy(run / OBS_NORMALIZATION, folder / OBS_NORMALIZATION)


def run_on_ray(jobs, opts) -> list:
    """Run the jobs as Ray tasks, one run each, retried where the worker is lost; returns the failed folders."""
    import cloudpickle
    import ray

    if not ray.is_initialized():
        # Ray starts its workers at niceness 15, which starves the training runs on a busy node.
        system_config = {"worker_niceness": 0} if opts.address is None else None
        ray.init(address=opts.address, runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}},
                 _system_config=system_config)
    cloudpickle.register_pickle_by_value(runner)  # workers need no import path for the runner

    @ray.remote(num_cpus=opts.cpus_per_run, num_gpus=opts.gpus_per_run, max_retries=RAY_TASK_RETRIES)
    def remote_run(job):
        return runner.run_one(*job, finish=collect_results)

    todo = [job for job in jobs if not runner.is_done(job[0], job[2])]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} runs already finished; submitting {len(todo)} Ray tasks",
          flush=True)
    pending = {remote_run.remote(job): job for job in todo}
    failed = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        folder, code = ray.get(ready[0])
        del pending[ready[0]]
        runner.report(folder, code, len(todo) - len(pending), len(todo))
        if code not in (0, None):
            failed.append(folder)
    return failed


def parse_args(argv=None):
    """Flags over the preset's values; the flags of the other setting (online or offline) are refused."""
    parser = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=list(PRESETS), default="small",
                        help="see above; paper, halfcheetah-150k[-norm] and hopper-200k run with "
                             "--truncation-as-terminal (the authors' time limits), small and sac-halfcheetah-50k "
                             "bootstrap through truncation (the correct default)")
    parser.add_argument("--envs", nargs="+", help="online: env ids (default: the preset's)")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), help="online: default: the preset's")
    parser.add_argument("--learning-starts", type=int, help="online: random warm-up steps")
    parser.add_argument("--truncation-as-terminal", action=argparse.BooleanOptionalAction, default=None,
                        help="online: treat time-limit truncation as terminal (the authors' setting; default: on "
                             "for --preset paper, halfcheetah-150k and hopper-200k, off, i.e. bootstrap through "
                             "truncation, for --preset small and sac-halfcheetah-50k)")
    parser.add_argument("--datasets", nargs="+", help="offline: dataset ids, e.g. alh-small/hopper/medium-v0")
    parser.add_argument("--methods", nargs="+", choices=list(OFFLINE_METHODS), help="offline: default: the preset's")
    parser.add_argument("--ablations", action=argparse.BooleanOptionalAction, default=None,
                        help="offline: add " + ", ".join(OFFLINE_ABLATIONS) + " (offline-paper: on, halfcheetah)")
    parser.add_argument("--ablation-envs", nargs="+",
                        help="offline: environments whose datasets get the ablations (default: the preset's; "
                             "offline-small: every dataset)")
    parser.add_argument("--namespace", help="offline: replace the datasets' namespace, e.g. mujoco for Minari's")
    parser.add_argument("--seeds", type=int)
    parser.add_argument("--first-seed", type=int, default=1,
                        help="the first seed (seeds first-seed, first-seed + 1, ...): fresh seeds for a planned test")
    parser.add_argument("--total-timesteps", type=int, help="environment steps (online) or gradient steps (offline)")
    parser.add_argument("--eval-frequency", type=int)
    parser.add_argument("--eval-episodes", type=int)
    parser.add_argument("--checkpoint-frequency", type=int,
                        help=f"steps between checkpoints that an interrupted sweep resumes from (default: "
                             f"{DEFAULT_CHECKPOINT_FREQUENCY} online, the preset's offline)")
    parser.add_argument("--results", type=Path, help="default: experiments/results/sweep_<preset>")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument("--jobs", type=int, default=os.cpu_count(), help="local backend: runs in parallel")
    parser.add_argument("--address", default=None, help="ray backend: address of an existing cluster ('auto')")
    parser.add_argument("--cpus-per-run", type=int, default=1, help="CPUs (and torch threads) per run")
    parser.add_argument("--gpus-per-run", type=float, default=0.0, help="ray backend: GPU fraction per run")
    opts = parser.parse_args(argv)
    opts.offline = opts.preset in OFFLINE_PRESETS
    foreign = [name for name in (ONLINE_ONLY if opts.offline else OFFLINE_ONLY) if getattr(opts, name) is not None]
    if foreign:
        setting = "an offline" if opts.offline else "an online"
        parser.error(f"{', '.join('--' + n.replace('_', '-') for n in foreign)} cannot be used with {setting} "
                     f"preset ({opts.preset})")
    for key, value in PRESETS[opts.preset].items():
        if getattr(opts, key) is None:
            setattr(opts, key, value)
    if opts.checkpoint_frequency is None:
        opts.checkpoint_frequency = DEFAULT_CHECKPOINT_FREQUENCY
    opts.results = opts.results or ROOT / "experiments" / "results" / f"sweep_{opts.preset}"
    for name in ("seeds", "first_seed", "total_timesteps", "eval_frequency", "eval_episodes", "jobs", "cpus_per_run",
                 "checkpoint_frequency"):
        if getattr(opts, name) <= 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    return opts


def check_ids(opts) -> None:
    """One sentence for an env id that is not registered, or a dataset that is not on this machine, before any run
    starts, rather than one failure per run. On Ray the datasets need only be where the workers run, so they are
    left to the runs there."""
    try:
        if not opts.offline:
            for env_id in opts.envs:
                env_spec(env_id)
        elif opts.backend == "local":
            for dataset_id in opts.datasets:
                if missing := missing_dataset(with_namespace(dataset_id, opts.namespace)):
                    raise ConfigError(missing)
    except ConfigError as e:
        raise SystemExit(f"sweep.py: error: {e}") from None


def describe(opts, jobs: list) -> str:
    """One line saying what the sweep is about to run."""
    if opts.offline:
        what = (f"offline sweep: {len(opts.datasets)} datasets, {len(jobs)} runs ({', '.join(opts.methods)}"
                f"{' + ablations' if opts.ablations else ''}; {opts.seeds} seeds), {opts.total_timesteps} gradient "
                f"steps")
    else:
        what = (f"sweep: {len(opts.envs)} envs x {len(opts.variants)} variants x {opts.seeds} seeds, "
                f"{opts.total_timesteps} steps ({opts.learning_starts} warm-up"
                f"{', truncation as terminal' if opts.truncation_as_terminal else ''})")
    return (f"{what}, evaluation every {opts.eval_frequency} steps over {opts.eval_episodes} episodes, "
            f"backend {opts.backend}, results in {opts.results}")


def main(argv=None):
    opts = parse_args(argv)
    jobs = build_offline_jobs(opts) if opts.offline else build_jobs(opts)
    missing = sorted({argv[0] for _, argv, _ in jobs if not Path(argv[0]).is_file()})
    if missing:  # one clear message rather than every run failing on its own
        raise SystemExit(f"sweep.py: error: no agent script {', '.join(missing)}")
    check_ids(opts)
    check_output_folder(opts.results)
    print(describe(opts, jobs), flush=True)
    if opts.backend == "ray":
        failed = run_on_ray(jobs, opts)
    else:
        failed = run_all(jobs, opts.jobs, finish=collect_results)
    if failed:
        raise SystemExit(f"sweep.py: error: {len(failed)} runs failed: " + ", ".join(f.name for f in failed))
    print(f"done; aggregate with: python -m experiments.aggregate --results {opts.results}")


if __name__ == "__main__":
    main()
