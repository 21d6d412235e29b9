"""D4RL-style offline datasets (docs/design.md#offline-setting), made on this machine in Minari's format
with the project's own plain TD3 as the behaviour agent: D4RL's and Minari's hosted datasets
cannot be downloaded here.

    python experiments/make_datasets.py --preset small        # Hopper-v4: random, medium, medium-replay
    python experiments/make_datasets.py --preset d4rl         # 3 envs x 5 kinds, 1M transitions each
    python experiments/make_datasets.py --preset small --kinds medium-expert   # adds expert, medium-expert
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
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import torch
from minari.data_collector import EpisodeBuffer
from minari.dataset.minari_dataset import parse_dataset_id
from minari.namespace import create_namespace, list_local_namespaces
from minari.storage import get_dataset_path

from cleanrl_alh.run_plumbing import save_atomically
from experiments.common import ROOT, call_script, code_revision, load_script
from experiments.runs import EVAL, read_eval_csv

ENV_NAMES = {"Hopper-v4": "hopper", "HalfCheetah-v4": "halfcheetah", "Walker2d-v4": "walker2d"}
# D4RL's reference returns (random, expert) of the normalised score, as in docs/design.md#offline-setting.
REF_RETURNS = {"Hopper-v4": (-20.272305, 3234.3), "HalfCheetah-v4": (-280.178953, 12135.0),
               "Walker2d-v4": (1.629008, 4592.3)}
KINDS = ["random", "medium", "medium-replay", "expert", "medium-expert"]
PRESETS = {
    "small": dict(envs=["Hopper-v4"], kinds=["random", "medium", "medium-replay"], size=100_000,
                  max_medium_steps=300_000, expert_steps=300_000, chunk=10_000, learning_starts=10_000),
    "d4rl": dict(envs=list(ENV_NAMES), kinds=list(KINDS), size=1_000_000, max_medium_steps=1_000_000,
                 expert_steps=1_000_000, chunk=10_000, learning_starts=25_000),
}
EVAL_EPISODES = 10
TD3_NAME = "TD3 (cleanrl_alh/td3_alh.py --no-hypothesis)"
AUTHOR = "cleanrl-alh (experiments/make_datasets.py)"
MADE_WITH = "alh_made_with"  # the metadata key that says how a dataset was made
STATE = "state.json"


@functools.cache
def td3():
    """The TD3 script as a module, loaded once: its Actor rebuilds the saved policies and its Args
    defaults are the limits the behaviour runs live with."""
    return load_script("td3_alh")


# ---------------------------------------------------------------- episodes and their sources


@dataclass
class Episode:
    """One episode as Minari stores it: T actions, rewards and flags, and T + 1 observations, the
    last being the true final observation s_T (never the next episode's first state)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray

    def to_buffer(self, observation_space: gym.spaces.Box, action_space: gym.spaces.Box) -> EpisodeBuffer:
        """Minari's episode buffer, in the dtypes of the env's spaces (the replay buffer holds float32
        observations; Hopper's space says float64), so that datasets of one env concatenate cleanly."""
        return EpisodeBuffer(observations=np.asarray(self.observations, observation_space.dtype),
                             actions=np.asarray(self.actions, action_space.dtype),
                             rewards=np.asarray(self.rewards, np.float64),
                             terminations=np.asarray(self.terminations, bool),
                             truncations=np.asarray(self.truncations, bool))


def dataset_id(namespace: str, env_id: str, kind: str) -> str:
    """``alh-small/hopper/medium-v0``: the namespace carries the budget, so datasets never collide."""
    return f"{namespace}/{ENV_NAMES[env_id]}/{kind}-v0"


def normalised_score(env_id: str, episode_return: float) -> float:
    """D4RL's normalised score: 0 for the random reference return, 100 for the expert one."""
    low, high = REF_RETURNS[env_id]
    return 100.0 * (episode_return - low) / (high - low)


def collection_seed(seed: int, kind: str) -> int:
    """The env and noise seed of one collected kind: far from the behaviour run's own training and
    evaluation seeds (seed, seed + 100_000 + step), and different for every kind."""
    return seed + 1_000_000 * (1 + KINDS.index(kind))


def collect_episodes(env_id: str, size: int, seed: int, policy: Callable[[np.ndarray], np.ndarray] | None = None,
                     noise: float = 0.0) -> list[Episode]:
    """Full episodes on ``gym.make(env_id)`` until ``size`` transitions, the last one cut there and
    marked truncated. ``policy`` None acts uniformly at random; otherwise its deterministic action
    plus Gaussian noise of ``noise`` x the action scale, clipped to the action bounds.

    The env resets with ``seed`` once and the actions draw from one generator seeded with ``seed``,
    so a collection can be replayed exactly."""
    env = gym.make(env_id)
    low, high = env.action_space.low, env.action_space.high
    noise_std = noise * (high - low) / 2.0
    rng = np.random.default_rng(seed)
    episodes, total = [], 0
    while total < size:
        obs, _ = env.reset(seed=None if episodes else seed)
        observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
        done = False
        while not done:
            if policy is None:
                action = rng.uniform(low, high)
            else:
                action = np.clip(policy(obs) + rng.normal(0.0, noise_std), low, high)
            action = action.astype(env.action_space.dtype)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += 1
            truncated = bool(truncated or (total == size and not terminated))
            for values, value in [(observations, obs), (actions, action), (rewards, reward),
                                  (terminations, terminated), (truncations, truncated)]:
                values.append(value)
            done = terminated or truncated
        episodes.append(Episode(np.stack(observations), np.stack(actions), np.asarray(rewards, np.float64),
                                np.asarray(terminations, bool), np.asarray(truncations, bool)))
    env.close()
    return episodes


def split_replay_buffer(data: Mapping[str, np.ndarray | torch.Tensor]) -> list[Episode]:
    """The rows of a td3_alh.py replay buffer (obs, next_obs, actions, rewards, dones, in insertion
    order) as episodes.

    An episode ends after row i when dones[i] (a termination: the buffer's dones hold terminations
    only) or when next_obs[i] is not obs[i + 1]: the vector env autoreset, so the next row starts a
    new episode and the end was a truncation. The last row ends a truncated episode unless it is a
    termination. Each episode's last observation is next_obs of its last row: the buffer stores the
    true final observation there, not the reset state."""
    obs, next_obs, actions, rewards, dones = (np.asarray(data[k]) for k in
                                              ("obs", "next_obs", "actions", "rewards", "dones"))
    dones = dones.reshape(-1).astype(bool)
    rewards = rewards.reshape(-1)
    restarts = np.append(np.any(next_obs[:-1] != obs[1:], axis=1), True)
    ends = np.flatnonzero(dones | restarts)
    episodes, start = [], 0
    for end in ends:
        rows = slice(start, end + 1)
        terminations = dones[rows].copy()
        truncations = np.zeros_like(terminations)
        truncations[-1] = not terminations[-1]
        episodes.append(Episode(np.concatenate([obs[rows], next_obs[end:end + 1]]), actions[rows], rewards[rows],
                                terminations, truncations))
        start = end + 1
    return episodes


def episodes_of(dataset: minari.MinariDataset) -> list[Episode]:
    """A stored dataset's episodes, e.g. to assemble medium-expert from the medium and expert datasets."""
    return [Episode(e.observations, e.actions, e.rewards, e.terminations, e.truncations)
            for e in dataset.iterate_episodes()]


def load_policy(model_path: Path, env_id: str) -> Callable[[np.ndarray], np.ndarray]:
    """The deterministic action of a saved td3_alh.py model (``--save-model``), on the CPU.

    The actor is td3_alh.py's own class, so the behaviour policy is exactly the network the run
    trained and evaluated; a model file holds tensors only and loads with weights_only=True."""
    saved = torch.load(model_path, map_location="cpu", weights_only=True)
    env = gym.make(env_id)
    actor = td3().Actor(env.observation_space.shape[0], env.action_space, 0, saved["args"].get("hidden_dim", 256))
    env.close()
    actor.load_state_dict(saved["actor"])
    actor.eval()

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return actor(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()

    return act


# ---------------------------------------------------------------- writing datasets


@contextlib.contextmanager
def datasets_path(path: Path) -> Iterator[None]:
    """Point Minari at another datasets folder for a while (it reads MINARI_DATASETS_PATH at every call)."""
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if previous is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def dataset_exists(dataset_id: str) -> bool:
    """Whether Minari would load ``dataset_id`` from the datasets folder (it looks for its data/)."""
    return (get_dataset_path(dataset_id) / "data").is_dir()


@functools.cache
def code_version() -> str:
    """The commit of this repository, so that a dataset names the code that made it."""
    return f"cleanrl-alh experiments/make_datasets.py, commit {code_revision()['commit'] or 'unknown'}"


def write_dataset(dataset_id: str, episodes: list[Episode], env_id: str, *, algorithm_name: str, description: str,
                  made_with: dict, overwrite: bool = False) -> minari.MinariDataset:
    """Store ``episodes`` as the Minari dataset ``dataset_id`` of ``env_id`` and return it, loaded back.

    The dataset records the env's spec (``recover_environment()`` makes the env again), D4RL's
    reference returns as ref_min_score / ref_max_score, ``algorithm_name``, ``description`` and,
    under the metadata key ``alh_made_with``, the JSON-able dict ``made_with``.

    Atomic: it is built in a hidden folder inside the datasets folder (same filesystem, and
    invisible to Minari's listings), then renamed into place, so a failure never leaves half a
    dataset under a valid id; the hidden folder goes in every case. With ``overwrite`` an existing
    dataset is replaced only once the new one is complete."""
    final = get_dataset_path(dataset_id)  # also creates the datasets folder, as Minari does
    if final.exists() and not overwrite:
        raise FileExistsError(f"dataset {dataset_id} already exists at {final}")
    spec = gym.spec(env_id)
    env = gym.make(spec)
    staging = Path(tempfile.mkdtemp(prefix=".building-", dir=get_dataset_path()))
    try:
        with datasets_path(staging), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="`author_email` is set to None")
            built = minari.create_dataset_from_buffers(
                dataset_id, [e.to_buffer(env.observation_space, env.action_space) for e in episodes],
                env=spec, eval_env=spec, algorithm_name=algorithm_name, author=AUTHOR, code_permalink=code_version(),
                ref_min_score=REF_RETURNS[env_id][0], ref_max_score=REF_RETURNS[env_id][1], description=description)
            built.storage.update_metadata({MADE_WITH: made_with})
        namespace = parse_dataset_id(dataset_id)[0]
        if namespace not in list_local_namespaces():
            create_namespace(namespace, description=f"D4RL-style offline datasets of {env_id} made locally by "
                                                    "experiments/make_datasets.py")
        if final.exists():
            os.replace(final, staging / "previous")
        try:
            os.replace(staging / dataset_id, final)
        except BaseException:
            if (staging / "previous").exists():
                os.replace(staging / "previous", final)
            raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        env.close()
    return minari.load_dataset(dataset_id)


def summary(dataset: minari.MinariDataset, env_id: str) -> str:
    """The one line the maker ends with per dataset: what a user checks before training on it."""
    returns = [float(np.sum(e.rewards)) for e in dataset.iterate_episodes()]
    mean = float(np.mean(returns))
    return (f"{dataset.spec.dataset_id}: {dataset.total_episodes} episodes, {dataset.total_steps} transitions, "
            f"mean episode return {mean:.1f}, normalised score {normalised_score(env_id, mean):.1f}")


# ---------------------------------------------------------------- behaviour policies


@dataclass
class Training:
    """One env's behaviour run: a plain TD3 run of td3_alh.py in ``folder``, trained chunk by chunk."""

    env_id: str
    folder: Path
    seed: int
    chunk: int
    learning_starts: int
    medium_fraction: float
    max_medium_steps: int
    expert_steps: int
    torch_threads: int

    @property
    def identity(self) -> dict:
        """The settings that the finished chunks and the chosen medium policy depend on."""
        return {"env_id": self.env_id, "seed": self.seed, "chunk": self.chunk, "learning_starts": self.learning_starts,
                "medium_fraction": self.medium_fraction, "max_medium_steps": self.max_medium_steps}

    @property
    def target_return(self) -> float:
        return self.medium_fraction * REF_RETURNS[self.env_id][1]


def load_state(training: Training) -> dict:
    """The run's progress (steps trained, chosen policies) from its json, or a fresh one; refuses a
    folder made with other settings, whose chunks would not be this command's."""
    path = training.folder / STATE
    if not path.is_file():
        return {"config": training.identity, "trained_steps": 0, "medium": None, "expert": None}
    state = json.loads(path.read_text())
    if state["config"] != training.identity:
        raise RuntimeError(f"the work folder {training.folder} was made with other settings ({state['config']}); "
                           "pass another --work-dir or delete that folder")
    return state


def save_state(training: Training, state: dict) -> None:
    save_atomically(json.dumps(state, indent=1, sort_keys=True).encode(), str(training.folder / STATE))


def run_folder(training: Training) -> Path | None:
    """The td3_alh.py run folder under the work folder's runs/, if one was started."""
    runs = sorted(p for p in (training.folder / "runs").glob("*") if p.is_dir())
    if len(runs) > 1:
        raise RuntimeError(f"expected one run folder in {training.folder / 'runs'}, found {len(runs)}")
    return runs[0] if runs else None


def last_evaluation(run: Path) -> tuple[int, float]:
    """(step, mean return) of the last evaluation in a run's eval.csv."""
    steps, returns = read_eval_csv(run / EVAL)
    return int(steps[-1]), float(returns[-1])


def train_chunk(training: Training, total_steps: int) -> float:
    """Train the run up to ``total_steps`` (one more chunk) and return its evaluation there.

    The first chunk starts the run; later ones resume its checkpoint (written every chunk). A chunk
    that was interrupted resumes from the last checkpoint; one whose json update was lost re-runs
    as a no-op (the checkpoint is already at ``total_steps``) that saves the model again."""
    run = run_folder(training)
    checkpoint = run / "checkpoint.pt" if run is not None else None
    argv = [str(ROOT / "cleanrl_alh" / "td3_alh.py"), "--env-id", training.env_id, "--no-hypothesis",
            "--seed", str(training.seed), "--total-timesteps", str(total_steps),
            "--learning-starts", str(training.learning_starts), "--checkpoint-frequency", str(training.chunk),
            "--eval-frequency", str(training.chunk), "--eval-episodes", str(EVAL_EPISODES), "--save-model",
            "--torch-threads", str(training.torch_threads), "--no-progress",
            "--runs-dir", str(training.folder / "runs")]
    if checkpoint is not None and checkpoint.is_file():
        argv += ["--resume", str(checkpoint)]
    elif run is not None:
        shutil.rmtree(run)  # interrupted before its first checkpoint: nothing to keep
    training.folder.mkdir(parents=True, exist_ok=True)
    code = call_script(argv, training.folder / "log.txt")
    if code != 0:
        raise RuntimeError(f"td3_alh.py failed (exit {code}) training {training.env_id} to {total_steps} steps; "
                           f"see {training.folder / 'log.txt'}")
    step, mean = last_evaluation(run_folder(training))
    if step != total_steps:
        raise RuntimeError(f"the last evaluation of {run_folder(training)} is at step {step}, not {total_steps}")
    return mean


def train_until(training: Training, state: dict, steps: int, purpose: str,
                stop: Callable[[float], bool] = lambda r: False) -> float:
    """Train chunk after chunk until ``steps`` or until ``stop(evaluation return)``, saving progress
    after each chunk (except the stopping one: the caller saves it with what it chose); returns the
    last evaluation return."""
    run = run_folder(training)
    if state["trained_steps"] and (run is None or not (run / "checkpoint.pt").is_file()):
        raise RuntimeError(f"{training.folder / STATE} records {state['trained_steps']} trained steps but the run's "
                           "checkpoint is gone; delete that folder to start again")
    eval_return = last_evaluation(run)[1] if state["trained_steps"] else math.nan
    while state["trained_steps"] < steps:
        target = state["trained_steps"] + training.chunk
        eval_return = train_chunk(training, target)
        state["trained_steps"] = target
        print(f"{training.env_id}: trained {target} of at most {steps} steps, evaluation return "
              f"{eval_return:.1f} ({purpose})", flush=True)
        if stop(eval_return):
            break
        save_state(training, state)
    return eval_return


def ensure_medium(training: Training) -> dict:
    """Choose (once) the medium policy and keep its model and the replay buffer up to it.

    Returns the json record: step, eval_return, target_return, reached, exploration_noise. The
    model and the buffer are copied out of the run before it trains on, since the run overwrites
    its model and checkpoint at every chunk."""
    state = load_state(training)
    if state["medium"] is not None:
        return state["medium"]
    eval_return = train_until(training, state, training.max_medium_steps,
                              f"medium target {training.target_return:.1f}", lambda r: r >= training.target_return)
    step, reached = state["trained_steps"], eval_return >= training.target_return
    if not reached:
        print(f"{training.env_id}: the medium target {training.target_return:.1f} was never reached by "
              f"{step} steps; the medium policy is the one at {step} steps", flush=True)
    run = run_folder(training)
    (model,) = run.glob("*.cleanrl_model")
    saved = torch.load(model, map_location="cpu", weights_only=True)
    ckpt = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False)  # our own file
    buffer = ckpt["replay_buffer"]
    if ckpt["step"] != step or buffer["size"] != step:
        raise RuntimeError(f"the checkpoint of {run} is at step {ckpt['step']} with {buffer['size']} rows, "
                           f"not {step}")
    save_atomically(model.read_bytes(), str(training.folder / "medium.cleanrl_model"))
    save_atomically({"size": buffer["size"], "data": buffer["data"]}, str(training.folder / "medium_replay.pt"))
    state["medium"] = {"step": step, "eval_return": eval_return, "target_return": training.target_return,
                       "reached": bool(reached), "exploration_noise": saved["args"]["exploration_noise"]}
    save_state(training, state)
    print(f"{training.env_id}: medium policy at {step} steps, evaluation return {eval_return:.1f}", flush=True)
    return state["medium"]


def ensure_expert(training: Training) -> dict:
    """Continue the run past the medium policy to --expert-steps and keep that model.

    Returns the json record: step and eval_return."""
    ensure_medium(training)
    state = load_state(training)
    if state["expert"] is not None and state["expert"]["step"] == training.expert_steps:
        return state["expert"]
    if state["trained_steps"] > training.expert_steps:
        raise RuntimeError(f"the run in {training.folder} is already at {state['trained_steps']} steps, past "
                           f"--expert-steps {training.expert_steps}; pass another --work-dir")
    eval_return = train_until(training, state, training.expert_steps, "towards the expert policy")
    (model,) = run_folder(training).glob("*.cleanrl_model")
    save_atomically(model.read_bytes(), str(training.folder / "expert.cleanrl_model"))
    state["expert"] = {"step": training.expert_steps, "eval_return": eval_return}
    save_state(training, state)
    print(f"{training.env_id}: expert policy at {training.expert_steps} steps, evaluation return "
          f"{eval_return:.1f}", flush=True)
    return state["expert"]


# ---------------------------------------------------------------- one dataset of each kind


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
    parser = argparse.ArgumentParser(prog="make_datasets.py", description=__doc__,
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
    opts = parser.parse_args(argv)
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
    return opts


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
    args = td3().Args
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
