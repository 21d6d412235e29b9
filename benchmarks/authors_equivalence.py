"""Our ALH-TD3 against the authors' released memTD3: the same weights, batches and random draws, compared.

    python benchmarks/authors_equivalence.py --authors-code DIR [--weak-steps 20] [--updates 20]
        [--rollout-episodes 2] [--episode-steps 1000] [--seed 0] [--tolerance 1e-4]

DIR is a checkout of github.com/nbtpj/ALH, which the user provides: this project holds none of the authors' code.
The script imports DIR/code/online/memTD3.py when it runs and calls it unchanged. At HalfCheetah-v4's sizes (|s| =
17, |a| = 6, actor, critics, M and phi 256 wide, d_H = 64, B = 256, B_mini = 128) it compares

1. weak-model steps: HypothesisModel.weak_model_update against memTD3.train_mem_step (M, phi, h_0, the losses);
2. the localized hypotheses of one batch: HypothesisModel.localized, fed the index matrix that memTD3's own
   sample_encode builds from a draw, against sample_encode on that draw;
3. the adaptive h' along HalfCheetah episodes: HypothesisObservationWrapper against memTD3.watch and forget, h'
   reset at every episode (ALH-a's data collection in both programs) and once (their evaluation,
   --authors-rollout);
4. whole TD3 updates: td3_alh.main itself, its replay buffer, hypothesis model and networks patched to hand out the
   batches and to start from the authors' weights, against memTD3.train (critics, delayed actor, targets, M, phi,
   h_0).

Each comparison starts both programs from the same weights: the authors' initial ones, mapped onto our layout
(their critic reads [s, a, h], ours [s, h, a]). Both get the same batches (HalfCheetah-v4 transitions of uniform
random actions, a few done flags set at random so that 1 - done is exercised) and the same random draws: where the
two draw by different calls (the split point k by numpy in theirs and by torch in ours; the index matrix), the draws
are made here and handed out by patching torch.randn_like, torch.randint and numpy.random.randint around the call,
each checked against the shape its caller asks for. The step phase is aligned: their update counter is set so that
it equals our global_step, so that the weak-model step and the delayed actor step fall on the same updates.

It prints one row per comparison, the largest absolute difference and, where that is not zero, why (the same
arithmetic in another order), and exits with 1 when a difference exceeds --tolerance, with 2 on bad input.
docs/design.md#checked-against-the-authors-code records a run and the differences that remain between the programs.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import importlib.util
import io
import math
import subprocess
import sys
import tempfile
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

import gymnasium as gym
import numpy as np
import torch

from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
from cleanrl_alh import td3_alh
from cleanrl_alh.plumbing.model_files import stacked

AUTHORS_FILE = Path("code") / "online" / "memTD3.py"
# What this script calls of their memTD3 (revision 3c9d811): checked before anything runs.
AUTHORS_API = ("mem", "actor", "actor_target", "critic", "critic_target", "initial_state", "train_mem_step",
               "train", "watch", "forget", "prev_state", "total_it")
DELTA_MEM = 10  # their weak-model period, fixed in memTD3.train; ours is --delta-mem's default


class BadInput(Exception):
    """A sentence for the user: the authors' code cannot be found, imported or used."""


class DrawMismatch(AssertionError):
    """The code asked for another random draw than the one prepared for it."""


@dataclass(frozen=True)
class Sizes:
    obs_dim: int = 17
    action_dim: int = 6
    hidden_dim: int = 256
    hypothesis_dim: int = 64
    batch_size: int = 256
    mini_batch_size: int = 128

    @property
    def tuple_dim(self) -> int:
        return self.obs_dim + self.action_dim + 1

    @property
    def learning_starts(self) -> int:
        """The first update's global_step: at least B (our scripts' rule) and a multiple of DELTA_MEM (so even), so
        that the first update holds a weak-model step and an actor step."""
        return DELTA_MEM * math.ceil(self.batch_size / DELTA_MEM)


# ---------------------------------------------------------------------------------------------------------------
# The authors' code, imported from the user's checkout
def load_authors_module(directory: str | Path):
    """Their memTD3 module, imported from DIR/code/online/memTD3.py; BadInput with one sentence otherwise."""
    directory = Path(directory)
    if not directory.is_dir():
        raise BadInput(f"--authors-code {directory} is not a directory: give a checkout of github.com/nbtpj/ALH.")
    path = directory / AUTHORS_FILE
    if not path.is_file():
        raise BadInput(f"--authors-code {directory} has no {AUTHORS_FILE}: give the root of a checkout of "
                       f"github.com/nbtpj/ALH.")
    spec = importlib.util.spec_from_file_location("authors_memTD3", path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))  # their modules import each other by bare name
    try:
        spec.loader.exec_module(module)
    except Exception as error:  # their file, any error: the user gets its type and message in one sentence
        raise BadInput(f"importing {path} failed: {type(error).__name__}: {error}") from None
    finally:
        sys.path.remove(str(path.parent))
    if not hasattr(module, "memTD3"):
        raise BadInput(f"{path} defines no memTD3 class: this benchmark was written for revision 3c9d811.")
    return module


def authors_revision(directory: str | Path) -> str:
    """The checkout's git commit, or a note when it is none (or has local changes in code/online)."""
    def git(*argv):
        return subprocess.run(["git", "-C", str(directory), *argv], capture_output=True, text=True, timeout=30)
    try:
        head = git("rev-parse", "HEAD")
        if head.returncode != 0:
            return "unknown (not a git checkout)"
        changed = git("status", "--porcelain", "--", str(AUTHORS_FILE.parent)).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return "unknown (git not available)"
    return head.stdout.strip() + (" with local changes in code/online" if changed else "")


def authors_agent(module, sizes: Sizes, max_action: float, seed: int):
    """Their memTD3 as their main.py builds it for a MuJoCo task (target noise scaled by max_action), seeded."""
    torch.manual_seed(seed)
    policy = module.memTD3(state_dim=sizes.obs_dim, action_dim=sizes.action_dim, max_action=max_action,
                           discount=0.99, tau=0.005, policy_noise=0.2 * max_action, noise_clip=0.5 * max_action,
                           policy_freq=2, device="cpu", hidden_dim=sizes.hidden_dim, hypo_dim=sizes.hypothesis_dim,
                           mini_batch_size=sizes.mini_batch_size)
    missing = [name for name in AUTHORS_API if not hasattr(policy, name)]
    if missing:
        raise BadInput(f"the authors' memTD3 has no {', '.join(missing)}: this benchmark was written for revision "
                       f"3c9d811.")
    return policy


def load_authors_weak_model(policy, source) -> None:
    """Give ``policy`` the M, phi and h_0 of another memTD3 (fresh optimiser states, as a new agent has)."""
    policy.mem.load_state_dict(copy.deepcopy(source.mem.state_dict()))
    with torch.no_grad():
        policy.initial_state.copy_(source.initial_state)


# ---------------------------------------------------------------------------------------------------------------
# Their parameters in our layout
def model_state_from_authors(mem_state: dict, initial_state: torch.Tensor) -> dict:
    """HypothesisModel's state dict from their MemFFW's and h_0: encoder -> encoder, decoder -> denoiser (both read
    their inputs in the same order: [s, a, r] for M, [x + noise, h] for phi)."""
    names = {"encoder": "encoder", "decoder": "denoiser"}
    state = {}
    for key, value in mem_state.items():
        part, _, rest = key.partition(".")
        state[f"{names[part]}.{rest}"] = value.detach().clone()
    state["h0"] = initial_state.detach().clone()
    return state


def actor_state_from_authors(actor_state: dict, ours: dict) -> dict:
    """Our Actor's state dict from theirs (l1, l2, l3 -> fc1, fc2, fc_mu; both read [s, h]); ``ours`` gives the
    buffers theirs lacks (action_scale and action_bias: their max_action * tanh is our tanh * 1 + 0 when the
    bounds are symmetric and equal, as HalfCheetah's)."""
    names = {"l1": "fc1", "l2": "fc2", "l3": "fc_mu"}
    state = {key: value.clone() for key, value in ours.items()}
    for key, value in actor_state.items():
        layer, _, kind = key.partition(".")
        state[f"{names[layer]}.{kind}"] = value.detach().clone()
    return state


def critic_states_from_authors(critic_state: dict, obs_dim: int, action_dim: int) -> tuple[dict, dict]:
    """(Q1's, Q2's) state dicts in our QNetwork layout from their Critic (l1-l3: Q1, l4-l6: Q2). Their first layers
    read [s, a, h], ours [s, h, a]: the columns are moved, not changed."""
    out = []
    for first in (1, 4):
        state = {}
        for n, ours in enumerate(("fc1", "fc2", "fc3")):
            weight = critic_state[f"l{first + n}.weight"].detach().clone()
            if ours == "fc1":
                s, a, h = weight.split([obs_dim, action_dim, weight.shape[1] - obs_dim - action_dim], dim=1)
                weight = torch.cat([s, h, a], dim=1)
            state[f"{ours}.weight"] = weight
            state[f"{ours}.bias"] = critic_state[f"l{first + n}.bias"].detach().clone()
        out.append(state)
    return out[0], out[1]


def largest_difference(ours: dict, theirs: dict) -> float:
    """max |ours - theirs| over every entry of two state dicts with the same keys and shapes."""
    if set(ours) != set(theirs):
        raise ValueError(f"the two state dicts differ in keys: {sorted(set(ours) ^ set(theirs))}")
    return max(float((ours[k].detach().double() - theirs[k].detach().double()).abs().max()) for k in ours)


def parts(state: dict, prefix: str) -> dict:
    return {key: value for key, value in state.items() if key.startswith(prefix)}


# ---------------------------------------------------------------------------------------------------------------
# The same random draws for both programs
class Tape:
    """Prepared draws handed out in order, each checked against the shape (and range) its caller asks for."""

    def __init__(self, name: str, values):
        self.name, self.values = name, deque(values)

    def take(self, shape=None, low=None, high=None):
        if not self.values:
            raise DrawMismatch(f"{self.name} was called once more than prepared for: the draws are out of step.")
        value = self.values.popleft()
        if shape is not None and tuple(np.shape(value)) != tuple(shape):
            raise DrawMismatch(f"{self.name} was asked for shape {tuple(shape)}, the prepared draw has "
                               f"{tuple(np.shape(value))}: the draws are out of step.")
        values = torch.as_tensor(value)
        if low is not None and not (low <= int(values.min()) and int(values.max()) < high):
            raise DrawMismatch(f"{self.name} was asked for integers in [{low}, {high}), the prepared draw leaves it.")
        return value


def _randint_bounds(args, kwargs):
    """(low, high, size) of a torch.randint call: randint(high, size) or randint(low, high, size)."""
    args = list(args)
    size = kwargs.pop("size", None)
    if size is None:
        size = args.pop()
    high = kwargs.get("high", args[-1])
    low = kwargs.get("low", args[0] if len(args) == 2 else 0)
    return low, high, tuple(size)


@contextlib.contextmanager
def handed_draws(normal=None, integers=None, numpy_integers=None):
    """Patch torch.randn_like (``normal``: tensors), torch.randint (``integers``: int64 tensors) and
    numpy.random.randint (``numpy_integers``: ints) to hand out the given draws in order; None leaves that function
    alone. Every draw must be used: a left-over one raises DrawMismatch, as a missing one does."""
    tapes, patches = [], []
    if normal is not None:
        tape = Tape("torch.randn_like", normal)

        def randn_like(input, **kwargs):
            value = tape.take(input.shape)
            return value.to(dtype=kwargs.get("dtype") or input.dtype, device=input.device).clone()
        tapes.append(tape)
        patches.append(mock.patch.object(torch, "randn_like", randn_like))
    if integers is not None:
        int_tape = Tape("torch.randint", integers)

        def randint(*args, **kwargs):
            low, high, size = _randint_bounds(args, dict(kwargs))
            value = int_tape.take(size, low, high)
            return value.to(device=kwargs.get("device") or value.device).clone()
        tapes.append(int_tape)
        patches.append(mock.patch.object(torch, "randint", randint))
    if numpy_integers is not None:
        np_tape = Tape("numpy.random.randint", numpy_integers)

        def numpy_randint(low, high=None, size=None, dtype=int):
            low, high = (0, low) if high is None else (low, high)
            return np_tape.take(None if size is None else np.shape(np.empty(size)), low, high)
        tapes.append(np_tape)
        patches.append(mock.patch.object(np.random, "randint", numpy_randint))
    with contextlib.ExitStack() as stack:
        for patch in patches:
            stack.enter_context(patch)
        yield
    left = [f"{tape.name}: {len(tape.values)}" for tape in tapes if tape.values]
    if left:
        raise DrawMismatch(f"prepared draws left unused ({', '.join(left)}): the draws are out of step.")


# ---------------------------------------------------------------------------------------------------------------
# Data
def collect_transitions(env_id: str, steps: int, seed: int) -> dict:
    """(s, a, r, s') of uniform random actions on ``env_id``, float32 (both replay buffers hand out float32)."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    rows = {"obs": [], "actions": [], "rewards": [], "next_obs": []}
    for _ in range(steps):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(rows, (obs, action, [reward], next_obs), strict=True):
            rows[key].append(np.asarray(value, np.float32))
        obs = env.reset()[0] if terminated or truncated else next_obs
    env.close()
    return {key: torch.as_tensor(np.stack(value)) for key, value in rows.items()}


def batches(transitions: dict, count: int, batch_size: int, generator: torch.Generator) -> list[dict]:
    """``count`` batches of our replay buffer's layout (dones (B, 1)), 5% of the done flags set at random."""
    out = []
    for _ in range(count):
        idx = torch.randint(len(transitions["obs"]), (batch_size,), generator=generator)
        batch = {key: value[idx].clone() for key, value in transitions.items()}
        batch["dones"] = (torch.rand(batch_size, 1, generator=generator) < 0.05).float()
        out.append(batch)
    return out


def authors_batch(batch: dict) -> tuple:
    """The same batch as their ReplayBuffer.sample returns it: (state, action, next_state, reward, not_done)."""
    return (batch["obs"].clone(), batch["actions"].clone(), batch["next_obs"].clone(), batch["rewards"].clone(),
            1.0 - batch["dones"])


@dataclass
class WeakDraws:
    k: int
    noise: list  # D(o1, h1), D(o, h2), D(o, h_0): the order both programs draw them in


def weak_draws(sizes: Sizes, generator: torch.Generator) -> WeakDraws:
    k = int(torch.randint(1, sizes.batch_size - 1, (1,), generator=generator))
    shapes = [(k, sizes.tuple_dim), (sizes.batch_size, sizes.tuple_dim), (sizes.batch_size, sizes.tuple_dim)]
    return WeakDraws(k, [torch.randn(shape, generator=generator) for shape in shapes])


def authors_index_layout(policy, draw: torch.Tensor, sizes: Sizes) -> torch.Tensor:
    """The (B, B_mini) index matrix that their sample_encode builds from the uniform ``draw``, read from their code:
    it is run on tuples whose first entry is the row number, with an encoder that records what it is given."""
    recorded = []

    class Recorder(torch.nn.Module):
        def forward(self, x):
            recorded.append(x[..., 0].round().long())
            return torch.zeros(*x.shape[:-1], sizes.hypothesis_dim)

    b = sizes.batch_size
    rows = torch.zeros(b, sizes.obs_dim)
    rows[:, 0] = torch.arange(b, dtype=torch.float32)
    encoder, policy.mem.encoder = policy.mem.encoder, Recorder()
    try:
        with torch.no_grad(), handed_draws(integers=[draw]):
            policy.mem.sample_encode(rows, torch.zeros(b, sizes.action_dim), torch.zeros(b), sizes.mini_batch_size)
    finally:
        policy.mem.encoder = encoder
    return recorded[0]


def own_count(layout: torch.Tensor) -> float:
    """How often, on average, row i's multiset holds row i itself."""
    return float((layout == torch.arange(len(layout)).unsqueeze(1)).sum(dim=1).float().mean())


# ---------------------------------------------------------------------------------------------------------------
# Our side
def our_model(sizes: Sizes, state: dict | None = None) -> HypothesisModel:
    """The HypothesisModel td3_alh.main builds (its flags' defaults, fused Adam), with ``state`` loaded."""
    args = td3_alh.Args()
    model = HypothesisModel(sizes.obs_dim, sizes.action_dim, hypothesis_dim=sizes.hypothesis_dim,
                            hidden_dim=sizes.hidden_dim, learning_rate=args.hypothesis_learning_rate,
                            h0_learning_rate=args.h0_learning_rate, sigma=args.sigma,
                            noise_scale=args.hypothesis_noise_scale, distance=args.hypothesis_distance, fused=True)
    if state is not None:
        model.load_state_dict(state)
    return model


def our_updates(start: dict, records: list[dict], sizes: Sizes, env_id: str, runs_dir: str) -> dict:
    """Run td3_alh.main for len(records) updates from the weights ``start``, and return its final networks (its model
    file's).

    main runs unchanged; four names are patched for the run: the plumbing's HypothesisModel (which
    hypotheses.hypothesis_source builds: it loads start["model"], and its localization_indices hands out the records'
    index matrices), td3_alh's Actor and TwinQNetwork (each network built loads start's actor or critics: the online
    ones, which the targets copy, and the ones drawn for the published runs' random stream) and ReplayBuffer (sample
    hands out the records' batches). torch.randn_like and torch.randint hand out the records' draws."""
    from cleanrl_alh.plumbing import hypotheses

    missing = [name for name in ("Actor", "TwinQNetwork", "ReplayBuffer", "Args", "main") if not hasattr(td3_alh, name)]
    if missing or not hasattr(hypotheses, "HypothesisModel"):
        raise RuntimeError(f"cleanrl_alh.td3_alh has no {', '.join(missing) or 'HypothesisModel in its plumbing'}, "
                           "which this benchmark patches: update it.")
    made = {"actors": 0, "critics": 0, "model": None}
    indices = deque(record["layout"] for record in records)
    batch_queue = deque(record["batch"] for record in records)

    class Model(hypotheses.HypothesisModel):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.load_state_dict(start["model"])
            made["model"] = self

        def localization_indices(self, batch_size, mini_batch_size, generator=None):
            return indices.popleft()

    class Buffer(td3_alh.ReplayBuffer):
        def sample(self, batch_size):
            return {key: value.clone() for key, value in batch_queue.popleft().items()}

    class LoadedActor(td3_alh.Actor):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.load_state_dict(start["actor"])
            made["actors"] += 1

    class LoadedCritics(td3_alh.TwinQNetwork):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.load_state_dict(stacked(dict(zip(("qf1", "qf2"), start["critics"], strict=True)), "qf1", "qf2"))
            made["critics"] += 1

    args = td3_alh.Args(env_id=env_id, learning_starts=sizes.learning_starts,
                        total_timesteps=sizes.learning_starts + len(records), buffer_size=sizes.learning_starts + 1,
                        batch_size=sizes.batch_size, mini_batch_size=sizes.mini_batch_size,
                        hidden_dim=sizes.hidden_dim, hypothesis_hidden_dim=sizes.hidden_dim,
                        hypothesis_dim=sizes.hypothesis_dim, delta_mem=DELTA_MEM, eval_frequency=10**9,
                        cuda=False, progress=False, runs_dir=runs_dir, seed=1, save_model=True)
    normal, integers = [], []
    for record in records:
        if record["weak"] is not None:
            normal += record["weak"].noise
            integers.append(torch.tensor([record["weak"].k]))
        normal.append(record["policy_noise"])
    with contextlib.ExitStack() as stack:
        for name, value in (("Actor", LoadedActor), ("TwinQNetwork", LoadedCritics), ("ReplayBuffer", Buffer)):
            stack.enter_context(mock.patch.object(td3_alh, name, value))
        stack.enter_context(mock.patch.object(hypotheses, "HypothesisModel", Model))
        stack.enter_context(handed_draws(normal=normal, integers=integers))
        stack.enter_context(contextlib.redirect_stdout(io.StringIO()))  # the run's own lines; the table follows
        td3_alh.main(args)
    if made["actors"] != 3 or made["critics"] != 3 or indices or batch_queue:
        raise RuntimeError(f"td3_alh.main built {made['actors']} actors and {made['critics']} twin critics (3 each "
                           f"expected: the online ones and two more for the random stream) and left {len(indices)} "
                           f"index matrices and {len(batch_queue)} batches: update this benchmark to the script.")
    (model_file,) = Path(runs_dir).glob("*/td3_alh.cleanrl_model")
    saved = torch.load(model_file, weights_only=True)
    return {"actor": saved["actor"], "critics": (saved["qf1"], saved["qf2"]), "target_actor": saved["target_actor"],
            "target_critics": (saved["qf1_target"], saved["qf2_target"]), "model": saved["hypothesis_model"]}


def update_records(transitions: dict, sizes: Sizes, count: int, generator: torch.Generator, layout) -> list[dict]:
    """Per update: its batch, its weak-model draws (or None where global_step % DELTA_MEM != 0), their uniform
    index draw, the index matrix ``layout(draw)`` (the one their code builds from it), and the target-policy
    noise."""
    records = []
    for n, batch in enumerate(batches(transitions, count, sizes.batch_size, generator)):
        step = sizes.learning_starts + n
        draw = torch.randint(0, sizes.batch_size, (sizes.batch_size, sizes.mini_batch_size), generator=generator)
        records.append({"batch": batch, "weak": weak_draws(sizes, generator) if step % DELTA_MEM == 0 else None,
                        "draw": draw, "layout": layout(draw),
                        "policy_noise": torch.randn(sizes.batch_size, sizes.action_dim, generator=generator)})
    return records


def authors_updates(policy, records: list[dict], sizes: Sizes) -> None:
    """memTD3.train once per record, on the record's batch and draws."""
    class FixedBatches:
        def __init__(self):
            self.queue = deque(authors_batch(record["batch"]) for record in records)

        def sample(self, batch_size):
            return self.queue.popleft()

    normal, integers, numpy_integers = [], [], []
    for record in records:
        if record["weak"] is not None:
            normal += record["weak"].noise
            numpy_integers.append(record["weak"].k)
        integers.append(record["draw"])
        normal.append(record["policy_noise"])
    # their counter is incremented before use: from here it equals our global_step at every update
    policy.total_it = sizes.learning_starts - 1
    buffer = FixedBatches()
    with handed_draws(normal=normal, integers=integers, numpy_integers=numpy_integers):
        for _ in records:
            policy.train(buffer, sizes.batch_size)


# ---------------------------------------------------------------------------------------------------------------
# The four comparisons
Row = tuple[str, float, str]


def compare_weak_steps(policy, transitions, sizes, steps, generator) -> list[Row]:
    model = our_model(sizes, model_state_from_authors(policy.mem.state_dict(), policy.initial_state))
    loss_difference, largest_loss = 0.0, 0.0
    for batch in batches(transitions, steps, sizes.batch_size, generator):
        draws = weak_draws(sizes, generator)
        s, a, r = batch["obs"], batch["actions"], batch["rewards"]
        with handed_draws(normal=draws.noise, numpy_integers=[draws.k]):
            theirs = policy.train_mem_step(s.clone(), a.clone(), r.clone())
        with handed_draws(normal=draws.noise, integers=[torch.tensor([draws.k])]):
            ours = model.weak_model_update(s, a, r)
        for our_key, their_key in (("weak_model_loss", "internal_mem_loss"), ("h0_distance", "D_train_mem_loss")):
            ours_value, theirs_value = float(ours[our_key]), float(theirs[their_key].detach())
            loss_difference = max(loss_difference, abs(ours_value - theirs_value))
            largest_loss = max(largest_loss, abs(theirs_value))
    state = model.state_dict()
    theirs = model_state_from_authors(policy.mem.state_dict(), policy.initial_state)
    why = "one encoder pass for o1 and o2, h's part of phi folded into its bias, fused Adam: float reorder"
    return [(f"M after {steps} weak-model steps", largest_difference(parts(state, "encoder"), parts(theirs, "encoder")),
             why),
            (f"phi after {steps} weak-model steps",
             largest_difference(parts(state, "denoiser"), parts(theirs, "denoiser")), why),
            (f"h_0 after {steps} weak-model steps", float((state["h0"] - theirs["h0"]).abs().max()), why),
            (f"weak-model loss and D(o, h_0) at every step (values up to {largest_loss:.2g})", loss_difference, why)]


def off_by_one_control(policy, transitions, sizes, generator) -> float:
    """How far one weak-model step moves M from theirs when ours is handed k + 1 (one more row in o1): the size of
    a difference that an off-by-one in the split would leave, against which the table's numbers read."""
    policy = copy.deepcopy(policy)
    model = our_model(sizes, model_state_from_authors(policy.mem.state_dict(), policy.initial_state))
    batch = batches(transitions, 1, sizes.batch_size, generator)[0]
    s, a, r = batch["obs"], batch["actions"], batch["rewards"]
    draws = weak_draws(sizes, generator)
    k = draws.k + 1 if draws.k < sizes.batch_size - 2 else draws.k - 1
    noise = [torch.cat([draws.noise[0], torch.randn(1, sizes.tuple_dim, generator=generator)])[:k], *draws.noise[1:]]
    with handed_draws(normal=draws.noise, numpy_integers=[draws.k]):
        policy.train_mem_step(s.clone(), a.clone(), r.clone())
    with handed_draws(normal=noise, integers=[torch.tensor([k])]):
        model.weak_model_update(s, a, r)
    theirs = model_state_from_authors(policy.mem.state_dict(), policy.initial_state)
    return largest_difference(parts(model.state_dict(), "encoder"), parts(theirs, "encoder"))


def compare_localized(policy, transitions, sizes, generator) -> Row:
    model = our_model(sizes, model_state_from_authors(policy.mem.state_dict(), policy.initial_state))
    batch = batches(transitions, 1, sizes.batch_size, generator)[0]
    s, a, r = batch["obs"], batch["actions"], batch["rewards"]
    draw = torch.randint(0, sizes.batch_size, (sizes.batch_size, sizes.mini_batch_size), generator=generator)
    layout = authors_index_layout(policy, draw, sizes)
    with torch.no_grad(), handed_draws(integers=[draw]):
        theirs = policy.mem.sample_encode(s, a, r, mini_batch_size=sizes.mini_batch_size)
    with torch.no_grad():
        ours = model.localized(s, a, r, sizes.mini_batch_size, layout)
    return (f"localized h of one batch (B = {sizes.batch_size}, B_mini = {sizes.mini_batch_size}), their indices",
            float((ours - theirs).abs().max()), "a gather-and-sum of B embeddings against the mean over B x B_mini "
                                                "encoder rows: float reorder")


def own_counts(policy, sizes, generator, draws: int = 20) -> tuple[float, float]:
    """(theirs, ours): how often row i's multiset holds row i itself, on average over ``draws`` index matrices."""
    def uniform():
        return torch.randint(0, sizes.batch_size, (sizes.batch_size, sizes.mini_batch_size), generator=generator)
    theirs = np.mean([own_count(authors_index_layout(policy, uniform(), sizes)) for _ in range(draws)])
    model = our_model(sizes)
    ours = np.mean([own_count(model.localization_indices(sizes.batch_size, sizes.mini_batch_size,
                                                         generator=generator)) for _ in range(draws)])
    return float(theirs), float(ours)


def compare_rollout(policy, sizes, env_id, episodes, episode_steps, seed, reset_each_episode) -> Row:
    """h' along ``episodes`` episodes of uniform random actions: our wrapper on the env, their watch on the same
    (s, a, r). Their forget() makes the next h' the live h_0, as our wrapper's reset does."""
    model = our_model(sizes, model_state_from_authors(policy.mem.state_dict(), policy.initial_state))
    env = HypothesisObservationWrapper(gym.make(env_id, max_episode_steps=episode_steps), model, adaptive=True,
                                       reset_hypothesis=reset_each_episode)
    env.action_space.seed(seed)
    difference, steps = 0.0, 0
    policy.forget()
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        if reset_each_episode:
            policy.forget()
        done = False
        while not done:
            action = env.action_space.sample()
            state = obs[: sizes.obs_dim]
            obs, reward, terminated, truncated, _ = env.step(action)
            policy.watch(state, action, reward)
            difference = max(difference, float(np.abs(obs[sizes.obs_dim:] - policy.prev_state.numpy()).max()))
            done, steps = terminated or truncated, steps + 1
    env.close()
    how = "reset at every episode (ALH-a's collection)" if reset_each_episode else \
        "reset once (their evaluation, --authors-rollout)"
    return (f"adaptive h' over {steps} steps, {how}", difference,
            "M on one tuple by matrix-vector products against Linear on a batch of one: float reorder")


def compare_updates(module, first, transitions, sizes, env_id, max_action, count, seed, generator) -> list[Row]:
    """``count`` whole TD3 updates from the same weights: td3_alh.main against memTD3.train."""
    policy = authors_agent(module, sizes, max_action, seed=seed + 1)
    load_authors_weak_model(policy, first)  # a trained M and a non-zero h_0, in both
    action_space = gym.make(env_id).action_space
    actor_like = td3_alh.Actor(sizes.obs_dim, action_space, sizes.hypothesis_dim, sizes.hidden_dim).state_dict()

    def mapped(p):
        return {"actor": actor_state_from_authors(p.actor.state_dict(), actor_like),
                "target_actor": actor_state_from_authors(p.actor_target.state_dict(), actor_like),
                "critics": critic_states_from_authors(p.critic.state_dict(), sizes.obs_dim, sizes.action_dim),
                "target_critics": critic_states_from_authors(p.critic_target.state_dict(), sizes.obs_dim,
                                                             sizes.action_dim),
                "model": model_state_from_authors(p.mem.state_dict(), p.initial_state)}

    records = update_records(transitions, sizes, count, generator,
                             lambda draw: authors_index_layout(policy, draw, sizes))
    start = mapped(policy)
    with tempfile.TemporaryDirectory() as runs_dir:
        ours = our_updates(start, records, sizes, env_id, runs_dir)
    authors_updates(policy, records, sizes)
    theirs = mapped(policy)
    weak = sum(record["weak"] is not None for record in records)
    actor_steps = sum((sizes.learning_starts + n) % 2 == 0 for n in range(count))  # policy_frequency 2 in both
    label = f"after {count} TD3 updates ({weak} weak-model, {actor_steps} actor steps)"
    why = "both critics in one batched matmul, lerp for the targets, fused Adam: float reorder"

    def both(key):
        return max(largest_difference(o, t) for o, t in zip(ours[key], theirs[key], strict=True))
    return [(f"critics {label}", both("critics"), why),
            (f"actor {label}", largest_difference(ours["actor"], theirs["actor"]), why),
            (f"target critics {label}", both("target_critics"), why),
            (f"target actor {label}", largest_difference(ours["target_actor"], theirs["target_actor"]), why),
            (f"M, phi and h_0 {label}", largest_difference(ours["model"], theirs["model"]), why)]


# ---------------------------------------------------------------------------------------------------------------
# Output
def format_table(rows: list[Row]) -> str:
    """A Markdown table: what was compared, the largest absolute difference, and why it is not zero (if not)."""
    lines = ["| compared | largest absolute difference | why not zero |", "| --- | --- | --- |"]
    for what, difference, why in rows:
        lines.append(f"| {what} | {difference:.1e} | {why if difference else '-'} |")
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--authors-code", required=True, metavar="DIR",
                        help="a checkout of github.com/nbtpj/ALH (the folder that holds code/online/memTD3.py)")
    parser.add_argument("--env-id", default="HalfCheetah-v4", help="the task whose transitions and sizes are used")
    parser.add_argument("--weak-steps", type=int, default=20, help="weak-model steps compared")
    parser.add_argument("--updates", type=int, default=20, help="whole TD3 updates compared")
    parser.add_argument("--rollout-episodes", type=int, default=2, help="episodes of adaptive h' compared")
    parser.add_argument("--episode-steps", type=int, default=1000, help="time limit of those episodes")
    parser.add_argument("--hidden-dim", type=int, default=256, help="width of actor, critics, M and phi")
    parser.add_argument("--batch-size", type=int, default=256, help="B (B_mini is B // 2)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tolerance", type=float, default=1e-4, help="exit 1 when a difference exceeds this")
    opts = parser.parse_args(argv)
    for name in ("weak_steps", "updates", "rollout_episodes", "episode_steps", "hidden_dim"):
        if getattr(opts, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be positive, got {getattr(opts, name)}.")
    if opts.batch_size < 4:
        parser.error(f"--batch-size must be at least 4 (a weak-model split, B_mini = B // 2), got {opts.batch_size}.")
    return opts


def run(opts: argparse.Namespace) -> int:
    module = load_authors_module(opts.authors_code)
    try:
        env = gym.make(opts.env_id)
    except gym.error.Error as error:
        raise BadInput(f"--env-id {opts.env_id} cannot be made: {error}") from None
    sizes = Sizes(obs_dim=env.observation_space.shape[0], action_dim=env.action_space.shape[0],
                  hidden_dim=opts.hidden_dim, batch_size=opts.batch_size, mini_batch_size=opts.batch_size // 2)
    max_action = float(env.action_space.high[0])
    if not (np.all(env.action_space.high == max_action) and np.all(env.action_space.low == -max_action)):
        raise BadInput(f"{opts.env_id}'s action bounds are not one symmetric [-m, m], which their max_action "
                       f"assumes: compare on a task such as HalfCheetah-v4.")
    env.close()
    generator = torch.Generator().manual_seed(opts.seed)
    transitions = collect_transitions(opts.env_id, max(2000, 2 * sizes.batch_size), opts.seed)
    policy = authors_agent(module, sizes, max_action, opts.seed)

    rows = compare_weak_steps(policy, transitions, sizes, opts.weak_steps, generator)
    rows.append(compare_localized(policy, transitions, sizes, generator))
    for reset_each_episode in (True, False):
        rows.append(compare_rollout(policy, sizes, opts.env_id, opts.rollout_episodes, opts.episode_steps,
                                    opts.seed, reset_each_episode))
    rows += compare_updates(module, policy, transitions, sizes, opts.env_id, max_action, opts.updates, opts.seed,
                            generator)
    control = off_by_one_control(policy, transitions, sizes, generator)
    their_own, ours_own = own_counts(policy, sizes, generator)

    print(f"authors' code: {Path(opts.authors_code) / AUTHORS_FILE}, revision {authors_revision(opts.authors_code)}")
    print(f"{opts.env_id}: |s| = {sizes.obs_dim}, |a| = {sizes.action_dim}, width {sizes.hidden_dim}, "
          f"d_H = {sizes.hypothesis_dim}, B = {sizes.batch_size}, B_mini = {sizes.mini_batch_size}; torch "
          f"{torch.__version__}, {torch.get_num_threads()} threads")
    print(format_table(rows))
    expected = 1 + (sizes.mini_batch_size - 1) / sizes.batch_size
    print(f"index draws (ours were fed theirs): row i's own tuple appears {their_own:.2f} times on average in its "
          f"multiset in theirs, {ours_own:.2f} in ours ({expected:.2f} expected), over 20 draws each")
    print(f"control (not in the table): one weak-model step with k + 1 in ours moves M {control:.1e} from theirs")
    worst = max(difference for _, difference, _ in rows)
    verdict = "agree" if worst <= opts.tolerance else "DIFFER"
    print(f"largest difference {worst:.1e}, tolerance {opts.tolerance:.0e}: the two programs {verdict}")
    return 0 if worst <= opts.tolerance else 1


def main(argv=None) -> int:
    opts = parse_args(argv)
    try:
        return run(opts)
    except BadInput as error:
        print(f"authors_equivalence: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
