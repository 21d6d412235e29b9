"""MuJoCo sweep (paper Sec. 4.3, 4.4, App. B) and offline grid (App. C): env ids (or dataset ids) x agent
variants x seeds, each run one process of td3_alh.py, ddpg_alh.py, sac_alh.py or td3_bc_alh.py, on a local
process pool or as Ray tasks.

    python experiments/sweep.py --preset small                       # this machine, under 90 min
    python experiments/sweep.py --preset paper --backend ray --address auto --results /shared/alh
    python experiments/aggregate.py --results experiments/results/sweep_small
    python experiments/sweep.py --preset offline-small               # ALH+BC, ALH, TD3+BC, BC on alh-small hopper
    python experiments/sweep.py --preset offline-paper --backend ray --address auto --results /shared/alh-offline
    python experiments/aggregate.py --results experiments/results/sweep_offline-small   # Tables 3, 4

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

Offline presets (App. C; datasets made by experiments/make_datasets.py or Minari's own):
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

from experiments import common
from experiments.common import ROOT, run_all, run_dir_inside
from experiments.runs import EVAL

ABLATIONS = ("detach", "localization", "adaptation")
ABLATION_SETTINGS = tuple(f"no-{a}" for a in ABLATIONS)  # an ablation's name in the variants and the reports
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

# td3_bc_alh.py's flags per offline method: ALH+BC is its default
OFFLINE_METHODS = {"alh-bc": [], "alh": ["--no-bc"], "td3-bc": ["--no-hypothesis"], "bc": ["--bc-only"],
                   **{f"alh-bc-no-{a}": [f"--no-{a}"] for a in ABLATIONS},
                   **{f"alh-no-{a}": ["--no-bc", f"--no-{a}"] for a in ABLATIONS}}
OFFLINE_MAIN_METHODS = ["alh-bc", "alh", "td3-bc", "bc"]
# the paper's Table 4 ablates both ALH+BC and ALH
OFFLINE_ABLATIONS = [f"{base}-no-{a}" for base in ("alh-bc", "alh") for a in ABLATIONS]
D4RL_ENVS = ["halfcheetah", "hopper", "walker2d"]
D4RL_QUALITIES = ["random", "medium", "medium-replay", "medium-expert", "expert"]
OFFLINE_PRESETS = {
    "offline-small": dict(datasets=[f"alh-small/hopper/{q}-v0" for q in ("random", "medium", "medium-replay")],
                          methods=OFFLINE_MAIN_METHODS, seeds=3, total_timesteps=10_000, eval_frequency=1_000,
                          eval_episodes=5, checkpoint_frequency=5_000, ablations=False, ablation_envs=None),
    "offline-paper": dict(datasets=[f"alh-d4rl/{e}/{q}-v0" for q in D4RL_QUALITIES for e in D4RL_ENVS],
                          methods=OFFLINE_MAIN_METHODS, seeds=5, total_timesteps=1_000_000, eval_frequency=5_000,
                          eval_episodes=10, checkpoint_frequency=50_000, ablations=True,
                          ablation_envs=["halfcheetah"]),
}
PRESETS = {**ONLINE_PRESETS, **OFFLINE_PRESETS}
# A Ray task whose worker dies (killed, out of memory, its node lost) runs again, resuming the run's checkpoint:
# Ray's default for tasks, stated so that it stays so.
RAY_TASK_RETRIES = 3
DEFAULT_CHECKPOINT_FREQUENCY = 5000  # online presets: what the flag defaulted to before the offline grid
ONLINE_ONLY = ("envs", "variants", "learning_starts", "truncation_as_terminal")
OFFLINE_ONLY = ("datasets", "methods", "ablations", "ablation_envs", "namespace")


def collect_results(folder: Path) -> None:
    """Keep the evaluation file at the top of the run folder, where aggregate.py reads it."""
    shutil.copy(run_dir_inside(folder) / EVAL, folder / EVAL)


def seed_flags(opts, seed: int) -> list[str]:
    """The seed and the budget, first after the method flags in every script's argv."""
    return ["--seed", str(seed), "--total-timesteps", str(opts.total_timesteps)]


def run_flags(opts, name: str) -> list[str]:
    """Evaluation, threads, checkpoints and device: the same flags for every script of both grids."""
    flags = ["--eval-frequency", str(opts.eval_frequency), "--eval-episodes", str(opts.eval_episodes),
             "--torch-threads", str(opts.cpus_per_run), "--checkpoint-frequency", str(opts.checkpoint_frequency),
             "--exp-name", name, "--no-progress"]
    return [*flags, "--no-cuda"] if opts.gpus_per_run == 0 else flags


def build_jobs(opts) -> list:
    """(folder, argv, config) of every online run; the small preset's argv is unchanged from earlier sweeps, so
    their finished runs are still recognised."""
    jobs = []
    time_limit = ["--truncation-as-terminal"] if getattr(opts, "truncation_as_terminal", False) else []
    # seed by seed (every task and variant of seed 1, then of seed 2, ...): an interrupted grid has balanced seeds
    for seed in range(1, opts.seeds + 1):
        for env_id in opts.envs:
            for variant in opts.variants:
                agent, flags = VARIANTS[variant]
                argv = [str(ROOT / "cleanrl_alh" / f"{agent}_alh.py"), "--env-id", env_id, *flags, *time_limit,
                        *seed_flags(opts, seed), "--learning-starts", str(opts.learning_starts),
                        *run_flags(opts, variant)]
                config = {"env_id": env_id, "variant": variant, "seed": seed, "argv": argv[1:]}
                jobs.append((opts.results / f"{env_id}__{variant}__seed{seed}", argv, config))
    return jobs


def with_namespace(dataset_id: str, namespace: str | None) -> str:
    """`ns/env/name-vN` with its namespace replaced, so one grid serves alh-d4rl and Minari's mujoco datasets."""
    if namespace is None:
        return dataset_id
    parts = dataset_id.split("/")
    return "/".join([namespace, *parts[1:]] if len(parts) > 2 else [namespace, *parts])


def dataset_env(dataset_id: str) -> str:
    """The environment of `ns/env/name-vN` (or `env/name-vN`): what --ablation-envs selects and Table 3 groups by."""
    parts = dataset_id.split("/")
    return parts[-2] if len(parts) > 1 else parts[0]


def offline_methods(opts, dataset_id: str) -> list[str]:
    """The methods of one dataset: --methods, plus the ablations where --ablations asks for them."""
    methods = list(opts.methods)
    if opts.ablations and (opts.ablation_envs is None or dataset_env(dataset_id) in opts.ablation_envs):
        methods += [m for m in OFFLINE_ABLATIONS if m not in methods]
    return methods


def offline_folder_name(dataset_id: str, method: str, seed: int) -> str:
    """One run folder per dataset, method and seed; '/' cannot be part of a folder name."""
    return f"{dataset_id.replace('/', '.')}__{method}__seed{seed}"


def build_offline_jobs(opts) -> list:
    """(folder, argv, config) of every run of td3_bc_alh.py in the offline grid."""
    jobs = []
    for dataset in opts.datasets:
        dataset_id = with_namespace(dataset, opts.namespace)
        for method in offline_methods(opts, dataset_id):
            for seed in range(1, opts.seeds + 1):
                argv = [str(ROOT / "cleanrl_alh" / "td3_bc_alh.py"), "--dataset-id", dataset_id,
                        *OFFLINE_METHODS[method], *seed_flags(opts, seed), *run_flags(opts, method)]
                config = {"dataset_id": dataset_id, "method": method, "seed": seed, "argv": argv[1:]}
                jobs.append((opts.results / offline_folder_name(dataset_id, method, seed), argv, config))
    return jobs


def run_on_ray(jobs, opts) -> list:
    """Run the jobs as Ray tasks, one run each, retried where the worker is lost; returns the failed folders."""
    import cloudpickle
    import ray

    if not ray.is_initialized():
        # Ray starts its workers at niceness 15, which starves the training runs on a busy node.
        system_config = {"worker_niceness": 0} if opts.address is None else None
        ray.init(address=opts.address, runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}},
                 _system_config=system_config)
    cloudpickle.register_pickle_by_value(common)  # workers need no import path for the runner

    @ray.remote(num_cpus=opts.cpus_per_run, num_gpus=opts.gpus_per_run, max_retries=RAY_TASK_RETRIES)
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
        if code not in (0, None):
            failed.append(folder)
    return failed


def parse_args(argv=None):
    """Flags over the preset's values; the flags of the other setting (online or offline) are refused."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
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
    for name in ("seeds", "total_timesteps", "eval_frequency", "eval_episodes", "jobs", "cpus_per_run",
                 "checkpoint_frequency"):
        if getattr(opts, name) <= 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    return opts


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
    print(describe(opts, jobs), flush=True)
    if opts.backend == "ray":
        failed = run_on_ray(jobs, opts)
    else:
        failed = run_all(jobs, opts.jobs, finish=collect_results)
    if failed:
        raise SystemExit(f"sweep.py: error: {len(failed)} runs failed: " + ", ".join(f.name for f in failed))
    print(f"done; aggregate with: python experiments/aggregate.py --results {opts.results}")


if __name__ == "__main__":
    main()
