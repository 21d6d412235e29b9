# Offline TD3+BC with hypotheses (ALH+BC, the ALH paper's Appendix C: the authors' offline memTD3),
# in the shape of CleanRL and CORL's td3_bc.py: ALH+BC by default, ALH: --no-bc, TD3+BC:
# --no-hypothesis, BC: --bc-only. It trains on a local Minari dataset and evaluates in the dataset's
# env, whose spec the model file keeps. `grep -n "# ALH"` lists ALH's lines.
import os
import random
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from alh_wrappers import HypothesisObservationWrapper
from cleanrl_alh.plumbing.checkpoints import (
    hypothesis_checkpoint,
    load_hypothesis_checkpoint,
    load_weights,
    set_rng_state,
)
from cleanrl_alh.plumbing.checks import check_alh_only, check_mini_batch, check_ranges, given_flags
from cleanrl_alh.plumbing.command_line import one_sentence_errors, parse_command_line
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.evaluation import evaluate_actor
from cleanrl_alh.plumbing.hypotheses import HypothesisArgs, hypothesis_source, mini_batch_size, uses_hypothesis
from cleanrl_alh.plumbing.minari_datasets import load_dataset
from cleanrl_alh.plumbing.model_files import ModelFile, evaluation_flags
from cleanrl_alh.plumbing.rules import LEARNER_RULES, non_negative, positive
from cleanrl_alh.plumbing.run import Run
from cleanrl_alh.plumbing.run_args import RunArgs


@dataclass
class Args(HypothesisArgs, RunArgs):
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    save_model: bool = False
    """whether to save the model (with the state statistics, the eval env) into `runs/{run_name}`"""

    # Algorithm specific arguments
    dataset_id: str = "alh-small/hopper/medium-v0"
    """the id of a Minari dataset under MINARI_DATASETS_PATH (experiments.offline.make_datasets')"""
    total_timesteps: int = 1000000
    """total number of gradient steps"""
    learning_rate: float = 3e-4
    """the learning rate of the actor's and the critics' optimizers"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient (default: 0.005)"""
    batch_size: int = 256
    """the batch size of sample from the dataset"""
    policy_noise: float = 0.2
    """the scale of policy noise"""
    noise_clip: float = 0.5
    """noise clip parameter of the Target Policy Smoothing Regularization"""
    policy_frequency: int = 2
    """the frequency of training policy (delayed); BC keeps it (the authors removed the critic)"""
    alpha: float = 2.5
    """TD3+BC's alpha: the critic term is weighted by lambda = alpha / mean |Q1(s, pi(s))|"""
    normalize_states: bool = True
    """normalise states by the dataset's mean and std + 1e-3 (in training and in evaluation)"""
    hidden_dim: int = 256
    """width of the actor's and the critics' two hidden layers"""
    bc: bool = True
    """add the behaviour cloning term to the actor loss; --no-bc: ALH (with --no-hypothesis: TD3)"""
    bc_only: bool = False
    """behaviour cloning alone (BC): the actor's MSE to the dataset's action, no critic, no h"""


# Flags that only mean something with hypotheses.
ABLATION_FIELDS = ["detach", "localization", "adaptation", "authors_rollout"]
HYPOTHESIS_FIELDS = ABLATION_FIELDS + [
    "hypothesis_dim", "hypothesis_hidden_dim", "hypothesis_learning_rate", "h0_learning_rate",
    "delta_mem", "mini_batch_size", "sigma", "hypothesis_noise_scale", "hypothesis_distance",
]
# Each numeric flag's rule, checked before anything is built.
NUMERIC_RULES = {
    **LEARNER_RULES,
    "learning_rate": (positive, "positive"),
    "policy_noise": (non_negative, "non-negative"),
    "noise_clip": (non_negative, "non-negative"),
    "policy_frequency": (positive, "positive"),
    "alpha": (non_negative, "a finite non-negative number"),
}
STATE_EPS = 1e-3  # added to the std, as in TD3+BC


def check_args(args: Args) -> None:
    check_ranges(args, NUMERIC_RULES)
    changed = given_flags(args, HYPOTHESIS_FIELDS)
    if args.bc_only and not args.bc:
        raise ConfigError("--bc-only and --no-bc contradict each other: BC is the behaviour "
                          "cloning term alone.")
    if args.bc_only and changed:
        raise ConfigError(f"--bc-only trains no critic and no hypothesis, so {', '.join(changed)} "
                          f"cannot apply; drop {'them' if len(changed) > 1 else 'it'}.")
    check_alh_only(args, ABLATION_FIELDS)
    if uses_hypothesis(args):  # ALH
        check_mini_batch(args.batch_size, args.mini_batch_size)  # ALH


def flatten_episodes(dataset):
    """Flat float32 arrays obs, actions, rewards, next_obs, dones of every transition.

    An episode holds T + 1 observations, so next_obs of its last step is its true final observation
    (also after a time-out, never the next episode's first); done is termination only."""
    parts = {name: [] for name in ("obs", "actions", "rewards", "next_obs", "dones")}
    for episode in dataset.iterate_episodes():
        observations = np.asarray(episode.observations, dtype=np.float32)
        parts["obs"].append(observations[:-1])
        parts["next_obs"].append(observations[1:])
        parts["actions"].append(np.asarray(episode.actions, dtype=np.float32))
        parts["rewards"].append(np.asarray(episode.rewards, dtype=np.float32))
        parts["dones"].append(np.asarray(episode.terminations, dtype=np.float32))
    data = {name: np.concatenate(chunks) for name, chunks in parts.items()}
    data["rewards"], data["dones"] = data["rewards"].reshape(-1, 1), data["dones"].reshape(-1, 1)
    for name in ("obs", "actions", "rewards", "next_obs"):
        if not np.isfinite(data[name]).all():
            raise ConfigError(f"the dataset {dataset.id!r} has non-finite {name}.")
    return data


def state_statistics(obs, normalize):
    if not normalize:
        return np.zeros(obs.shape[1], np.float32), np.ones(obs.shape[1], np.float32)
    return obs.mean(0).astype(np.float32), (obs.std(0) + STATE_EPS).astype(np.float32)


def reference_scores(dataset):
    """(ref_min_score, ref_max_score) of the dataset's metadata, or None (then raw returns only)."""
    metadata = dataset.storage.metadata
    low, high = metadata.get("ref_min_score"), metadata.get("ref_max_score")
    if low is None or high is None or not np.isfinite([low, high]).all() or low == high:
        print(f"the dataset {dataset.id!r} has no usable reference scores (ref_min_score="
              f"{low}, ref_max_score={high}): reporting raw returns only, no normalized score.")
        return None
    return float(low), float(high)


def normalizer(ref):
    if ref is None:
        return None
    low, high = ref
    return lambda ret: 100.0 * (ret - low) / (high - low)


def to_tensors(data, obs_mean, obs_std, device):
    """The dataset once on the training device, states normalised: sampling never uses the host."""
    rows = {**data, "obs": (data["obs"] - obs_mean) / obs_std}
    rows["next_obs"] = (data["next_obs"] - obs_mean) / obs_std
    return {k: torch.tensor(v, dtype=torch.float32, device=device) for k, v in rows.items()}


def make_eval_env(env_spec, obs_mean, obs_std, model=None, adaptive=True, reset_h=True):  # ALH
    """The dataset's evaluation environment (its EnvSpec) seeing the training statistics; h' then
    adapts on normalised states."""
    env = gym.make(env_spec)
    space = gym.spaces.Box(-np.inf, np.inf, env.observation_space.shape, np.float32)
    normalised = lambda o: ((o - obs_mean) / obs_std).astype(np.float32)  # noqa: E731
    env = gym.wrappers.TransformObservation(env, normalised, space)
    if model is not None:  # ALH: observations become [s, h'], h' adapting after every step
        env = HypothesisObservationWrapper(env, model, adaptive, reset_h)  # ALH
    return env


# ALGO LOGIC: initialize agent here:
class QNetwork(nn.Module):
    def __init__(self, obs_dim, action_dim, hypothesis_dim=0, hidden_dim=256):  # ALH: d_H
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + hypothesis_dim + action_dim, hidden_dim)  # ALH: [s, h, a]
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc3 = nn.Linear(hidden_dim, 1)

    def forward(self, x, a, h=None):  # ALH: h
        x = torch.cat([x, a] if h is None else [x, h, a], 1)  # ALH
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return self.fc3(x)


class Actor(nn.Module):
    def __init__(self, obs_dim, action_space, hypothesis_dim=0, hidden_dim=256):  # ALH: d_H
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + hypothesis_dim, hidden_dim)  # ALH: [s, h]
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc_mu = nn.Linear(hidden_dim, action_space.shape[0])
        # action rescaling
        action_scale = (action_space.high - action_space.low) / 2.0
        self.register_buffer("action_scale", torch.tensor(action_scale, dtype=torch.float32))
        action_bias = (action_space.high + action_space.low) / 2.0
        self.register_buffer("action_bias", torch.tensor(action_bias, dtype=torch.float32))

    def forward(self, x, h=None):  # ALH: h
        x = x if h is None else torch.cat([x, h], 1)  # ALH
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        x = torch.tanh(self.fc_mu(x))
        return x * self.action_scale + self.action_bias


def evaluate(actor, model, env_spec, obs_mean, obs_std, args, device, seed):  # ALH: model
    """The returns of deterministic episodes from a fresh env; h' starts at the live h_0 in every
    episode (once an evaluation, with --authors-rollout) and adapts unless --no-adaptation."""
    reset_h = not args.authors_rollout  # ALH
    env = make_eval_env(env_spec, obs_mean, obs_std, model, args.adaptation, reset_h)  # ALH: model
    return evaluate_actor(env, actor, device, args.eval_episodes, seed)[0]


def main(args: Args):
    check_args(args)
    dataset, env_spec = load_dataset(args.dataset_id)
    arrays = flatten_episodes(dataset)
    obs_mean, obs_std = state_statistics(arrays["obs"], args.normalize_states)
    ref = reference_scores(dataset)
    score = normalizer(ref)
    obs_dim, action_space = arrays["obs"].shape[1], dataset.action_space
    action_dim = action_space.shape[0]
    dataset_name = args.dataset_id.replace("/", "_")
    run_name = f"{dataset_name}__{args.exp_name}__{args.seed}__{int(time.time())}"
    required = ("args", "actor", "step", "rng", "run_name", "obs_mean", "eval_rows")
    run = Run(args, "td3_bc_alh", run_name, required=required, monitor_gym=False)
    saved = run.checkpoint
    if saved is not None and not (np.array_equal(saved["obs_mean"].numpy(), obs_mean)
                                  and np.array_equal(saved["obs_std"].numpy(), obs_std)):
        raise ConfigError(f"the dataset {args.dataset_id!r} changed since the checkpoint was "
                          "written (other state statistics); start a fresh run.")

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    buffer = to_tensors(arrays, obs_mean, obs_std, device)
    n_rows = len(arrays["obs"])
    action_low = torch.as_tensor(action_space.low, dtype=torch.float32, device=device)
    action_high = torch.as_tensor(action_space.high, dtype=torch.float32, device=device)
    model = hypothesis_source(args, obs_dim, action_dim, device)  # ALH: M, phi and h_0 (or None)
    critic = not args.bc_only

    h_dim = args.hypothesis_dim if model is not None else 0  # ALH
    actor = Actor(obs_dim, action_space, h_dim, args.hidden_dim).to(device)  # ALH
    qf1 = QNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
    qf2 = QNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
    actor_params = list(actor.parameters())
    networks = {"actor": actor}
    if critic:
        target_actor = Actor(obs_dim, action_space, h_dim, args.hidden_dim).to(device)  # ALH
        qf1_target = QNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
        qf2_target = QNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
        target_actor.load_state_dict(actor.state_dict())
        qf1_target.load_state_dict(qf1.state_dict())
        qf2_target.load_state_dict(qf2.state_dict())
        networks.update(qf1=qf1, qf2=qf2, target_actor=target_actor)
        networks.update(qf1_target=qf1_target, qf2_target=qf2_target)
        critic_params = list(qf1.parameters()) + list(qf2.parameters())
        if model is not None and not args.detach:  # ALH: the no-detach ablation: they also train M
            critic_params += list(model.encoder.parameters())  # ALH
            actor_params += list(model.encoder.parameters())  # ALH
        q_optimizer = torch.optim.Adam(critic_params, lr=args.learning_rate, fused=True)
        online = list(qf1.parameters()) + list(qf2.parameters()) + list(actor.parameters())
        targets = list(qf1_target.parameters()) + list(qf2_target.parameters())
        targets += list(target_actor.parameters())
    actor_optimizer = torch.optim.Adam(actor_params, lr=args.learning_rate, fused=True)
    optimizers = {"actor_optimizer": actor_optimizer}
    if critic:
        optimizers["q_optimizer"] = q_optimizer
    b_mini = mini_batch_size(args.batch_size, args.mini_batch_size)  # ALH

    if saved is not None:
        load_weights(args.resume, "td3_bc_alh", saved, {**networks, **optimizers})
        load_hypothesis_checkpoint(model, saved)  # ALH
        set_rng_state(saved["rng"], device)

    def agent_state():
        """What the model file holds: the networks, and what evaluation needs without the dataset."""
        # env_spec, a JSON string: --evaluate-model rebuilds the evaluation env from it
        state = {"dataset_id": args.dataset_id, "env_spec": env_spec.to_json()}
        state.update(obs_mean=torch.as_tensor(obs_mean), obs_std=torch.as_tensor(obs_std))
        low, high = (None, None) if ref is None else ref
        state.update(ref_min_score=low, ref_max_score=high)
        state.update({key: module.state_dict() for key, module in networks.items()})
        if model is not None:  # ALH
            state["hypothesis_model"] = model.state_dict()  # ALH
        return state

    losses, hyp_losses = {}, {}  # ALH
    for global_step in run.steps():
        # ALGO LOGIC: training on a uniform batch of the dataset.
        idx = torch.randint(n_rows, (args.batch_size,), device=device)
        data = {name: tensor[idx] for name, tensor in buffer.items()}
        s, a, r = data["obs"], data["actions"], data["rewards"]
        h = None  # ALH
        if model is not None:  # ALH: the weak-model step, then one localized h per sample
            if global_step % args.delta_mem == 0:  # ALH
                hyp_losses = model.weak_model_update(s, a, r)  # ALH: normalised states, raw rewards
            indices = model.localization_indices(args.batch_size, b_mini)  # ALH
            h = model.localized(s, a, r, b_mini, indices, args.detach, args.localization)  # ALH

        if critic:
            with torch.no_grad():
                h_next = None if h is None else h.detach()  # ALH: the same h'_i serves s_i and s'_i
                clipped_noise = (torch.randn_like(a) * args.policy_noise).clamp(
                    -args.noise_clip, args.noise_clip
                ) * target_actor.action_scale
                next_state_actions = target_actor(data["next_obs"], h_next) + clipped_noise  # ALH
                next_state_actions = next_state_actions.clamp(action_low, action_high)
                qf1_next_target = qf1_target(data["next_obs"], next_state_actions, h_next)  # ALH: h
                qf2_next_target = qf2_target(data["next_obs"], next_state_actions, h_next)  # ALH: h
                min_qf_next_target = torch.min(qf1_next_target, qf2_next_target)
                next_q_value = r + (1 - data["dones"]) * args.gamma * min_qf_next_target

            qf1_a_values = qf1(s, a, h)  # ALH: h
            qf2_a_values = qf2(s, a, h)  # ALH: h
            qf1_loss = F.mse_loss(qf1_a_values, next_q_value)
            qf2_loss = F.mse_loss(qf2_a_values, next_q_value)
            qf_loss = qf1_loss + qf2_loss

            # optimize the model
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()
            losses.update(qf1_loss=qf1_loss.detach(), qf2_loss=qf2_loss.detach())
            losses["qf_loss"] = qf_loss.detach() / 2.0

        if global_step % args.policy_frequency == 0:
            if model is not None and not args.detach:  # ALH: the critic step changed M: h' again
                h = model.localized(s, a, r, b_mini, indices, False, args.localization)  # ALH
            pi = actor(s, h)  # ALH: h
            if critic:
                qf1.requires_grad_(False)  # the actor step needs no gradient of its weights
                q = qf1(s, pi, h)  # ALH: h
                if args.bc:
                    lmbda = args.alpha / q.abs().mean().detach()
                    bc_loss = F.mse_loss(pi, a)
                    actor_loss = -lmbda * q.mean() + bc_loss
                    losses.update(bc_loss=bc_loss.detach(), **{"lambda": lmbda})
                else:
                    actor_loss = -q.mean()
            else:
                actor_loss = F.mse_loss(pi, a)
                losses["bc_loss"] = actor_loss.detach()
            actor_optimizer.zero_grad()
            actor_loss.backward()
            actor_optimizer.step()
            losses["actor_loss"] = actor_loss.detach()
            if critic:
                qf1.requires_grad_(True)
                # update the target network
                with torch.no_grad():
                    torch._foreach_lerp_(targets, online, args.tau)

        if (global_step + 1) % args.log_frequency == 0:
            if critic:
                losses["qf1_values"] = qf1_a_values.detach().mean()
            run.log_losses(losses, global_step, hyp_losses)  # ALH: hyp_losses

        if run.evaluation_due(global_step):
            step, seed = global_step + 1, args.seed + 100_000 + global_step + 1
            returns = evaluate(actor, model, env_spec, obs_mean, obs_std, args, device, seed)  # ALH
            run.record_evaluation(step, returns, score=score)

        if run.checkpoint_due(global_step):
            state = {**agent_state(), **hypothesis_checkpoint(model)}  # ALH: model
            state.update({key: opt.state_dict() for key, opt in optimizers.items()})
            run.save_checkpoint(global_step + 1, state, device, {**losses, **hyp_losses})  # ALH

    run.finish(agent_state())
    return run.eval_rows


def load_model(path, device=None, **flags):
    """A model file, with the networks its flags build: --evaluate-model's and experiments' door.
    Its evaluation env and state statistics are the file's (the dataset is not opened)."""
    f = ModelFile(path, Args, "td3_bc_alh", "TD3+BC", device, **flags)
    dims = f.obs_dim, f.action_space.shape[0], f.h_dim  # ALH: f.h_dim
    qf1, qf2 = QNetwork(*dims, f.args.hidden_dim), QNetwork(*dims, f.args.hidden_dim)
    actor = Actor(f.obs_dim, f.action_space, f.h_dim, f.args.hidden_dim)  # ALH: f.h_dim
    return f.load(actor=actor, **({} if f.args.bc_only else {"qf1": qf1, "qf2": qf2}))


def evaluate_model(args: Args):
    """--evaluate-model: the file's actor, built from its own flags, over --eval-episodes, with its
    state statistics in the evaluation env it keeps: the mean and std return (and score)."""
    flags = evaluation_flags(args)  # refuses the flags the model file holds
    check_args(args)
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    f = load_model(args.evaluate_model, **flags)
    if not args.adaptation and f.model is None:  # ALH
        raise ConfigError(f"{f.path!r} holds a model without hypotheses, so --no-adaptation cannot "
                          "apply; drop it.")
    env = f.env_spec, f.obs_mean, f.obs_std
    return f.report(evaluate(f.actor, f.model, *env, f.args, f.device, args.seed + 200_000))  # ALH


if __name__ == "__main__":
    with one_sentence_errors("td3_bc_alh"):
        args = parse_command_line(Args, "td3_bc_alh")  # --resume PATH alone: the checkpoint's flags
        (evaluate_model if args.evaluate_model else main)(args)
