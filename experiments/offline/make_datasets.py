"""D4RL-style offline datasets (docs/design.md#offline-setting), made on this machine in Minari's format
with the project's own plain TD3 as the behaviour agent: D4RL's and Minari's hosted datasets
cannot be downloaded here.

    python -m experiments.offline.make_datasets --preset small        # Hopper-v4: random, medium, medium-replay
    python -m experiments.offline.make_datasets --preset d4rl         # 3 envs x 5 kinds, 1M transitions each
    python -m experiments.offline.make_datasets --preset small --kinds medium-expert   # adds expert, medium-expert
    python -c "import minari; print(minari.load_dataset('alh-small/hopper/medium-v0'))"

Presets (every value can be overridden by its flag):
  small: Hopper-v4; random, medium, medium-replay; 100k transitions per dataset; medium policy
         searched up to 300k training steps (expert, if asked for: 300k); checks every 10k steps;
         10k random warm-up steps.
  d4rl:  Hopper-v4, HalfCheetah-v4, Walker2d-v4; every kind; 1M transitions (medium-expert: 2M);
         medium searched up to 1M steps, expert at 1M steps; checks every 10k steps; 25k warm-up.

Kinds, as in D4RL:
  random         uniform random actions.
  medium         the TD3 policy of the first check whose evaluation return (10 episodes) reaches
                 --medium-fraction (default 1/3) of D4RL's reference expert return, or the policy at
                 --max-medium-steps if none does; it acts deterministically plus Gaussian noise of
                 --behaviour-noise x the action scale (D4RL's SAC policies were stochastic).
  medium-replay  the whole replay buffer of that run up to the medium policy, in insertion order
                 (its size is that step count, not --size; the buffer held float32 values).
  expert         the same run continued to --expert-steps, acting as medium does.
  medium-expert  the medium episodes followed by the expert episodes.

Datasets get the ids <namespace>/<env>/<kind>-v0 (namespace default alh-<preset>, so datasets of
different budgets never share an id: pass --namespace when overriding budgets) and live where
Minari keeps datasets (MINARI_DATASETS_PATH, default ~/.minari/datasets). An existing dataset is
skipped unless --overwrite. Training runs live in --work-dir (default
experiments/results/datasets_work/<preset>), one folder per env; a repeated command reuses the
finished chunks and the chosen policies, and resumes an interrupted chunk from its checkpoint.
Read a dataset's making back with dataset.storage.metadata["alh_made_with"].

This module is the command and makes one dataset of each kind; d4rl.py names and scores the datasets,
train_behaviour.py trains the behaviour policies, collect.py gathers the episodes and minari_writer.py writes them.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import minari
import numpy as np
import torch
from minari.dataset.minari_dataset import parse_dataset_id
from minari.storage import get_dataset_path

from cleanrl_alh import td3_alh
from experiments.offline.collect import collect_episodes, collection_seed, episodes_of, load_policy, split_replay_buffer
from experiments.offline.d4rl import ENV_NAMES, KINDS, dataset_id, normalised_score
from experiments.offline.minari_writer import MADE_WITH, dataset_exists, write_dataset
from experiments.offline.train_behaviour import EVAL_EPISODES, Training, ensure_expert, ensure_medium
from experiments.shared.outputs import check_output_folder
from experiments.shared.runner import ROOT

PRESETS = {
    "small": dict(envs=["Hopper-v4"], kinds=["random", "medium", "medium-replay"], size=100_000,
                  max_medium_steps=300_000, expert_steps=300_000, chunk=10_000, learning_starts=10_000),
    "d4rl": dict(envs=list(ENV_NAMES), kinds=list(KINDS), size=1_000_000, max_medium_steps=1_000_000,
                 expert_steps=1_000_000, chunk=10_000, learning_starts=25_000),
}
TD3_NAME = "TD3 (cleanrl_alh/td3_alh.py --no-hypothesis)"


def summary(dataset: minari.MinariDataset, env_id: str) -> str:
    """The one line the maker ends with per dataset: what a user checks before training on it."""
    returns = [float(np.sum(e.rewards)) for e in dataset.iterate_episodes()]
    mean = float(np.mean(returns))
    return (f"{dataset.spec.dataset_id}: {dataset.total_episodes} episodes, {dataset.total_steps} transitions, "
            f"mean episode return {mean:.1f}, normalised score {normalised_score(env_id, mean):.1f}")


def policy_record(training: Training, record: dict) -> dict:
    """How a behaviour policy was made, for a dataset's metadata."""
    return {"algorithm": TD3_NAME, "training_steps": record["step"], "evaluation_return": record["eval_return"],
            "evaluation_episodes": EVAL_EPISODES, "chunk": training.chunk, "learning_starts": training.learning_starts,
            "seed": training.seed, **{k: record[k] for k in ("target_return", "reached") if k in record}}


def describe_policy(policy: dict) -> str:
    words = (f"the {policy['algorithm']} policy after {policy['training_steps']} training steps (evaluation return "
             f"{policy['evaluation_return']:.1f} over {policy['evaluation_episodes']} episodes")
    if "reached" in policy:
        outcome = "reached" if policy["reached"] else "never reached, so the last allowed policy"
        words += (f"; medium target {policy['target_return']:.1f}, {outcome}, checked every {policy['chunk']} "
                  "steps")
    return words + ")"


def build(kind: str, env_id: str, opts: argparse.Namespace, training: Training) -> minari.MinariDataset:
    """Make the dataset of one kind for one env (training its behaviour policy first if needed)."""
    made_with = {"kind": kind, "env_id": env_id, "seed": opts.seed, "maker": "experiments/make_datasets.py"}
    noisy = f"deterministic action + Gaussian noise {opts.behaviour_noise} x action scale, clipped"
    if kind == "random":
        episodes = collect_episodes(env_id, opts.size, collection_seed(opts.seed, kind))
        algorithm = "uniform random"
        made_with.update(size=opts.size, policy=algorithm)
        how = f"{opts.size} transitions of uniformly random actions"
    elif kind in ("medium", "expert"):
        record = ensure_medium(training) if kind == "medium" else ensure_expert(training)
        policy = load_policy(training.folder / f"{kind}.cleanrl_model", env_id)
        episodes = collect_episodes(env_id, opts.size, collection_seed(opts.seed, kind), policy, opts.behaviour_noise)
        algorithm = TD3_NAME
        made_with.update(size=opts.size, behaviour_noise=opts.behaviour_noise, policy=policy_record(training, record))
        how = f"{opts.size} transitions of {describe_policy(made_with['policy'])}, {noisy}"
    elif kind == "medium-replay":
        record = ensure_medium(training)
        buffer = torch.load(training.folder / "medium_replay.pt", map_location="cpu", weights_only=True)
        episodes = split_replay_buffer({k: v.numpy() for k, v in buffer["data"].items()})
        algorithm = TD3_NAME
        made_with.update(size=buffer["size"], exploration_noise=record["exploration_noise"],
                         policy=policy_record(training, record))
        how = (f"the whole replay buffer ({buffer['size']} transitions, {training.learning_starts} random warm-up "
               f"steps, then exploration noise {record['exploration_noise']}) of the run up to "
               f"{describe_policy(made_with['policy'])}")
    else:  # medium-expert: the two datasets made just before it
        parts = [minari.load_dataset(dataset_id(opts.namespace, env_id, k)) for k in ("medium", "expert")]
        episodes = [e for part in parts for e in episodes_of(part)]
        algorithm = TD3_NAME
        medium, expert = (p.storage.metadata[MADE_WITH] for p in parts)
        made_with.update(size=sum(p.total_steps for p in parts), behaviour_noise=opts.behaviour_noise,
                         parts=[p.spec.dataset_id for p in parts],
                         policy={"medium": medium["policy"], "expert": expert["policy"]})
        how = f"the episodes of {parts[0].spec.dataset_id} followed by those of {parts[1].spec.dataset_id}"
    description = (f"D4RL-style {kind} dataset of {env_id}: {how}; seed {opts.seed}. Made locally by "
                   "experiments/make_datasets.py of cleanrl-alh; details under the metadata key "
                   f"'{MADE_WITH}'.")
    return write_dataset(dataset_id(opts.namespace, env_id, kind), episodes, env_id, algorithm_name=algorithm,
                         description=description, made_with=made_with, overwrite=opts.overwrite)


def make_env_datasets(env_id: str, opts: argparse.Namespace) -> list[str]:
    """Make every requested kind for one env, skipping existing ones; returns their summary lines."""
    training = Training(env_id, opts.work_dir / env_id, opts.seed, opts.chunk, opts.learning_starts,
                        opts.medium_fraction, opts.max_medium_steps, opts.expert_steps, opts.torch_threads)
    lines = []
    for kind in opts.kinds:
        name = dataset_id(opts.namespace, env_id, kind)
        if dataset_exists(name) and not opts.overwrite:
            print(f"{name}: exists, skipped (--overwrite to make it again)", flush=True)
            dataset = minari.load_dataset(name)
        else:
            print(f"{name}: making it", flush=True)
            start = time.time()
            dataset = build(kind, env_id, opts, training)
            print(f"{name}: written in {time.time() - start:.0f} s", flush=True)
        lines.append(summary(dataset, env_id))
    return lines


# ---------------------------------------------------------------- command line


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m experiments.offline.make_datasets", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=list(PRESETS), default="small")
    parser.add_argument("--envs", nargs="+", choices=list(ENV_NAMES), help="default: the preset's")
    parser.add_argument("--kinds", nargs="+", choices=KINDS,
                        help="default: the preset's (medium-expert also makes medium and expert)")
    parser.add_argument("--size", type=int, help="transitions per collected dataset")
    parser.add_argument("--medium-fraction", type=float, default=1 / 3,
                        help="the medium policy's evaluation return must reach this fraction of D4RL's expert return")
    parser.add_argument("--max-medium-steps", type=int, help="training steps after which medium is taken anyway")
    parser.add_argument("--expert-steps", type=int, help="training steps of the expert policy")
    parser.add_argument("--chunk", type=int, help="training steps between checks (and checkpoints)")
    parser.add_argument("--learning-starts", type=int, help="random warm-up steps of the behaviour agent")
    parser.add_argument("--behaviour-noise", type=float, default=0.1,
                        help="Gaussian std of medium and expert actions, as a fraction of the action scale")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--work-dir", type=Path, help="default: experiments/results/datasets_work/<preset>")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--namespace", help="default: alh-<preset>")
    parser.add_argument("--overwrite", action="store_true", help="make existing datasets again")
    parser.add_argument("--dataset-id", help="make this one dataset, alh-<preset>/<env>/<kind>-v0: its preset, env "
                                             "and kind (what td3_bc_alh.py asks for when a dataset is missing)")
    opts = parser.parse_args(argv)
    if opts.dataset_id:
        try:
            opts.preset, env_id, kind = parse_made_id(opts.dataset_id)
        except ValueError as error:
            parser.error(str(error))
        opts.envs, opts.kinds = [env_id], [kind]
    for key, value in PRESETS[opts.preset].items():
        if getattr(opts, key) is None:
            setattr(opts, key, value)
    opts.namespace = opts.namespace or f"alh-{opts.preset}"
    opts.work_dir = opts.work_dir or ROOT / "experiments" / "results" / "datasets_work" / opts.preset
    opts.envs = list(dict.fromkeys(opts.envs))
    wanted = set(opts.kinds) | ({"medium", "expert"} if "medium-expert" in opts.kinds else set())
    opts.kinds = [k for k in KINDS if k in wanted]
    error = check_opts(opts)
    if error:
        parser.error(error)
    check_output_folder(opts.work_dir, "the behaviour runs' folder", "--work-dir")
    return opts


def parse_made_id(made_id: str) -> tuple[str, str, str]:
    """(preset, env id, kind) of a dataset id this command gives with a preset's namespace
    (``alh-small/hopper/medium-v0``); a ValueError that says what to do for any other id."""
    namespace, _, rest = made_id.partition("/")
    env_name, _, name = rest.partition("/")
    preset, kind = namespace.removeprefix("alh-"), name.removesuffix("-v0")
    envs = {name: env_id for env_id, name in ENV_NAMES.items()}
    if not namespace.startswith("alh-") or preset not in PRESETS or env_name not in envs or kind not in KINDS:
        raise ValueError(f"--dataset-id {made_id!r} is not alh-<preset>/<env>/<kind>-v0 of a preset "
                         f"({', '.join(PRESETS)}), an env ({', '.join(envs)}) and a kind ({', '.join(KINDS)}): "
                         "make it again with the command that made it (its --namespace and flags).")
    return preset, envs[env_name], kind


def check_opts(opts: argparse.Namespace) -> str | None:
    """The first flag that cannot work, as one sentence, or None."""
    for name in ("size", "chunk", "max_medium_steps", "expert_steps", "torch_threads"):
        if getattr(opts, name) <= 0:
            return f"--{name.replace('_', '-')} must be positive, got {getattr(opts, name)}."
    if opts.seed < 0:
        return f"--seed must be non-negative, got {opts.seed}."
    if not 0 <= opts.medium_fraction <= 1:
        return f"--medium-fraction must be in [0, 1], got {opts.medium_fraction}."
    if not 0 <= opts.behaviour_noise < math.inf:
        return f"--behaviour-noise must be non-negative and finite, got {opts.behaviour_noise}."
    if opts.max_medium_steps % opts.chunk or opts.expert_steps % opts.chunk:
        return (f"--max-medium-steps ({opts.max_medium_steps}) and --expert-steps ({opts.expert_steps}) must be "
                f"multiples of --chunk ({opts.chunk}), since the run is checkpointed once per chunk.")
    if opts.expert_steps < opts.max_medium_steps:
        return (f"--expert-steps ({opts.expert_steps}) must be at least --max-medium-steps "
                f"({opts.max_medium_steps}): the expert continues the run past the medium policy.")
    args = td3_alh.Args
    if opts.learning_starts < args.batch_size:
        return (f"--learning-starts ({opts.learning_starts}) must be at least td3_alh.py's batch size "
                f"({args.batch_size}).")
    if opts.max_medium_steps > args.buffer_size:
        return (f"--max-medium-steps ({opts.max_medium_steps}) must be at most td3_alh.py's replay buffer size "
                f"({args.buffer_size}), so that medium-replay holds every transition in order.")
    try:
        parse_dataset_id(dataset_id(opts.namespace, opts.envs[0], opts.kinds[0]))
    except ValueError:
        return f"--namespace {opts.namespace!r} is not a Minari namespace (letters, digits, '-', '_' and '/')."
    return None


def main(argv: list[str] | None = None) -> list[str]:
    """Make the datasets; returns the summary lines it prints at the end."""
    opts = parse_args(argv)
    torch.set_num_threads(opts.torch_threads)
    print(f"datasets: {', '.join(opts.envs)} x {', '.join(opts.kinds)}; {opts.size} transitions each; medium at "
          f"{opts.medium_fraction:.3g} of D4RL's expert return (checked every {opts.chunk} steps, at most "
          f"{opts.max_medium_steps}); expert at {opts.expert_steps} steps; namespace {opts.namespace}; datasets "
          f"folder {get_dataset_path()}; behaviour runs in {opts.work_dir}", flush=True)
    try:
        lines = [line for env_id in opts.envs for line in make_env_datasets(env_id, opts)]
    except (RuntimeError, FileExistsError) as error:
        raise SystemExit(f"make_datasets.py: error: {error}") from None
    print("\n".join(lines), flush=True)
    return lines


if __name__ == "__main__":
    main()
