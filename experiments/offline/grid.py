"""The offline grid (paper App. C): its methods (td3_bc_alh.py's flags), datasets and presets, what a dataset id
says (namespace, environment, the authors' dataset of the same kind), and the (folder, argv, config) of every run;
experiments/sweep.py runs it."""

from __future__ import annotations

from experiments.shared.grids import ABLATIONS, run_flags, seed_flags
from experiments.shared.runner import ROOT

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


def authors_dataset(dataset: str, authors: dict) -> str | None:
    """The authors' D4RL dataset of the same environment and quality as our ``dataset`` (ns/env/quality-vN)."""
    env, name = dataset_env(dataset), dataset.split("/")[-1].rsplit("-v", 1)[0]
    return next((d for d in authors if dataset_env(d) == env and d.split("/")[-1].rsplit("-v", 1)[0] == name), None)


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
            for seed in range(opts.first_seed, opts.first_seed + opts.seeds):
                argv = [str(ROOT / "cleanrl_alh" / "td3_bc_alh.py"), "--dataset-id", dataset_id,
                        *OFFLINE_METHODS[method], *seed_flags(opts, seed), *run_flags(opts, method)]
                config = {"dataset_id": dataset_id, "method": method, "seed": seed, "argv": argv[1:]}
                jobs.append((opts.results / offline_folder_name(dataset_id, method, seed), argv, config))
    return jobs
