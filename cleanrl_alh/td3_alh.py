# TD3 with hypotheses (ALH, ICML 2024) in the shape of CleanRL's td3_continuous_action.py: ALH-g
# by default, ALH-a: --adaptive, TD3: --no-hypothesis. `grep -n "# ALH"` lists ALH's lines.
import copy
import os
import random
import time
from dataclasses import dataclass
from functools import partial
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from alh_wrappers import HypothesisObservationWrapper, split_observation
from alh_wrappers.stand_in import FOLDED, bias_step_groups, fold_constant_h, stand_in_hypothesis
from cleanrl_alh.plumbing.checkpoints import online_checkpoint, resume_training
from cleanrl_alh.plumbing.checks import check_online_args
from cleanrl_alh.plumbing.command_line import one_sentence_errors, parse_command_line
from cleanrl_alh.plumbing.env_ids import check_env_spaces
from cleanrl_alh.plumbing.eval_outputs import EvalOutputs
from cleanrl_alh.plumbing.evaluation import evaluate_actor, value_reader
from cleanrl_alh.plumbing.hypotheses import HypothesisArgs, acting_h, hypothesis_source, mini_batch_size
from cleanrl_alh.plumbing.model_files import ModelFile, evaluation_flags, online_entries, stacked, unstacked
from cleanrl_alh.plumbing.obs_maps import fit_obs_normalization, run_inputs
from cleanrl_alh.plumbing.replay_buffer import ReplayBuffer
from cleanrl_alh.plumbing.rules import ONLINE_RULES, non_negative, positive
from cleanrl_alh.plumbing.run import Run
from cleanrl_alh.plumbing.run_args import OnlineRunArgs


@dataclass
class Args(HypothesisArgs, OnlineRunArgs):
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    capture_video: bool = False
    """whether to capture videos of the agent performances (check out `runs/{run_name}/videos`)"""
    save_model: bool = False
    """whether to save the model into the `runs/{run_name}` folder"""

    # Algorithm specific arguments
    env_id: str = "Hopper-v4"
    """the id of the environment"""
    total_timesteps: int = 1000000
    """total timesteps of the experiments"""
    learning_rate: float = 3e-4
    """the learning rate of the optimizer"""
    buffer_size: int = int(1e6)
    """the replay memory buffer size"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient (default: 0.005)"""
    batch_size: int = 256
    """the batch size of sample from the reply memory"""
    policy_noise: float = 0.2
    """the scale of policy noise"""
    exploration_noise: float = 0.1
    """the scale of exploration noise"""
    learning_starts: int = 25000
    """timestep to start learning"""
    policy_frequency: int = 2
    """the frequency of training policy (delayed)"""
    noise_clip: float = 0.5
    """noise clip parameter of the Target Policy Smoothing Regularization"""
    truncation_as_terminal: bool = False
    """treat time-limit truncation as terminal (the authors' setting); default: bootstrap"""
    hidden_dim: int = 256
    """width of the actor's and the critics' two hidden layers (the authors' case study: 64)"""

    # ALH specific arguments (beside HypothesisArgs')
    adaptive: bool = False
    """collect training data with the adaptive h' (ALH-a); default: with the live h_0 (ALH-g)"""
    stand_in_hypothesis: Literal["none", "zero", "constant", "start-only", "bias-step"] = "none"
    """--no-hypothesis controls: ALH's input width fed h = 0 or a random unit h, or plain networks
    started as that h's ('start-only', 'bias-step'); alh_wrappers/stand_in.py"""
    bias_scheme: bool = False
    """MultiNormEnv: training starts in U(200, 260), zero warm-up actions, no exploration noise"""


# Each numeric flag's rule, checked before anything is built.
NUMERIC_RULES = {
    **ONLINE_RULES,
    "learning_rate": (positive, "positive"),
    "policy_frequency": (positive, "positive"),
    "policy_noise": (non_negative, "non-negative"),
    "exploration_noise": (non_negative, "non-negative"),
    "noise_clip": (non_negative, "non-negative"),
}


def check_args(args: Args) -> None:
    check_online_args(args, NUMERIC_RULES)


def make_env(env_id, seed, idx, capture_video, run_dir, inputs, model=None, adaptive=False,
             reset_h=True):  # ALH: model, adaptive, reset_h
    def thunk():
        if capture_video and idx == 0:
            env = inputs.make(env_id, render_mode="rgb_array")  # gym.make, the obs map
            env = gym.wrappers.RecordVideo(env, os.path.join(run_dir, "videos"))
        else:
            env = inputs.make(env_id)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        if model is not None:  # ALH: observations become [s, h'], h' adapting after every step
            env = HypothesisObservationWrapper(  # ALH
                env, model, adaptive, reset_h, inputs.hypothesis
            )
        env.action_space.seed(seed)
        return env

    return thunk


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


class TwinQNetwork(nn.Module):
    """Q1 and Q2, weights stacked (index 0: Q1): one batched matmul a layer gives both, (2, B, 1)."""

    def __init__(self, obs_dim, action_dim, hypothesis_dim=0, hidden_dim=256):  # ALH: d_H
        super().__init__()
        q1, q2 = (QNetwork(obs_dim, action_dim, hypothesis_dim, hidden_dim) for _ in "12")  # ALH
        for name in ("fc1", "fc2", "fc3"):
            one, two = getattr(q1, name), getattr(q2, name)
            layer = nn.Module()
            layer.weight = nn.Parameter(torch.stack([one.weight.detach(), two.weight.detach()]))
            layer.bias = nn.Parameter(torch.stack([one.bias.detach(), two.bias.detach()]))
            setattr(self, name, layer)

    def forward(self, x, a, h=None):  # ALH: h
        x = torch.cat([x, a] if h is None else [x, h, a], 1).expand(2, -1, -1)  # ALH
        x = F.relu(torch.baddbmm(self.fc1.bias.unsqueeze(1), x, self.fc1.weight.mT))
        x = F.relu(torch.baddbmm(self.fc2.bias.unsqueeze(1), x, self.fc2.weight.mT))
        return torch.baddbmm(self.fc3.bias.unsqueeze(1), x, self.fc3.weight.mT)

    def q(self, i, x, a, h=None):  # ALH: h
        x = torch.cat([x, a] if h is None else [x, h, a], 1)  # ALH
        x = F.relu(F.linear(x, self.fc1.weight[i], self.fc1.bias[i]))
        x = F.relu(F.linear(x, self.fc2.weight[i], self.fc2.bias[i]))
        return F.linear(x, self.fc3.weight[i], self.fc3.bias[i])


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


def evaluate(actor, model, args, seed, inputs, capture_states=False):  # ALH: model
    """(returns, episodes, last h') of deterministic episodes; h' starts at the live h_0 in each
    episode (the first only, with --authors-rollout) and adapts unless --no-adaptation."""
    adaptive, reset_h = args.adaptation, not args.authors_rollout  # ALH
    env = make_env(args.env_id, seed, 0, False, "", inputs, model, adaptive, reset_h)()  # ALH
    device = actor.action_scale.device
    return evaluate_actor(env, actor, device, args.eval_episodes, seed, inputs, capture_states)


def main(args: Args):
    check_args(args)
    obs_space, action_space = check_env_spaces(args.env_id, "TD3", args.bias_scheme)
    run = Run(args, "td3_alh", f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}")
    outputs = EvalOutputs(run)  # eval_states.npz, value_curves.npz, the last h'
    inputs = run_inputs(obs_space, args)  # --bias-scheme, the states the networks and M read
    obs_dim, action_dim = obs_space.shape[0], action_space.shape[0]

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    model = hypothesis_source(args, obs_dim, action_dim, device)  # ALH: M, phi and h_0, or a fixed h

    # env setup: SAME_STEP autoreset, so that a step is one transition and episodes end in final_obs
    envs = gym.vector.SyncVectorEnv(
        [make_env(args.env_id, args.seed, 0, args.capture_video, run.dir, inputs, model, args.adaptive)],  # ALH
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    low, high = envs.single_action_space.low, envs.single_action_space.high
    bounds = torch.tensor(np.array([low, high]), dtype=torch.float32, device=device)

    folded = args.stand_in_hypothesis in FOLDED  # ALH: drawn with a constant h, then folded
    h_dim = args.hypothesis_dim if model is not None or folded else 0  # ALH
    actor = Actor(obs_dim, action_space, h_dim, args.hidden_dim)  # ALH
    qf = TwinQNetwork(obs_dim, action_dim, h_dim, args.hidden_dim)  # ALH
    for _ in range(2):  # the published runs drew two agents more (the targets): the same stream
        Actor(obs_dim, action_space, h_dim, args.hidden_dim)  # ALH
        TwinQNetwork(obs_dim, action_dim, h_dim, args.hidden_dim)  # ALH
    constant_h = stand_in_hypothesis("constant", args.hypothesis_dim, args.seed)  # ALH
    if folded:  # ALH: W_h h into the first biases
        fold_constant_h([actor.fc1, qf.fc1], obs_dim, constant_h)  # ALH
    actor, qf = actor.to(device), qf.to(device)
    target_actor, qf_target = copy.deepcopy(actor), copy.deepcopy(qf)
    # ALH: the --no-detach ablation: the actor's and the critics' losses also train M's encoder
    encoder = list(model.encoder.parameters()) if args.hypothesis and not args.detach else []  # ALH
    q_params = list(qf.parameters()) + encoder  # ALH
    actor_params = list(actor.parameters()) + encoder  # ALH
    if args.stand_in_hypothesis == "bias-step":  # ALH: the folded biases learn faster
        lr = args.learning_rate
        q_params = bias_step_groups(q_params, qf.fc1.bias, lr, constant_h)  # ALH
        actor_params = bias_step_groups(actor_params, actor.fc1.bias, lr, constant_h)  # ALH
    q_optimizer = torch.optim.Adam(q_params, lr=args.learning_rate, fused=True)
    actor_optimizer = torch.optim.Adam(actor_params, lr=args.learning_rate, fused=True)
    online = list(qf.parameters()) + list(actor.parameters())
    targets = list(qf_target.parameters()) + list(target_actor.parameters())

    rb = ReplayBuffer(args.buffer_size, obs_dim, action_dim, device)
    b_mini = mini_batch_size(args.batch_size, args.mini_batch_size)  # ALH

    if (saved := run.checkpoint) is not None:
        actor.load_state_dict(saved["actor"])
        target_actor.load_state_dict(saved["target_actor"])
        qf.load_state_dict(stacked(saved, "qf1", "qf2"))
        qf_target.load_state_dict(stacked(saved, "qf1_target", "qf2_target"))
        actor_optimizer.load_state_dict(saved["actor_optimizer"])
        q_optimizer.load_state_dict(saved["q_optimizer"])
        envs, obs = resume_training(saved, envs, rb, model, device, inputs)  # ALH: model
    else:
        # TRY NOT TO MODIFY: start the game
        obs, _ = envs.reset(seed=args.seed)

    def networks():
        """What the model file holds: the networks, M and the last evaluation's h'."""
        state = {"actor": actor.state_dict(), "target_actor": target_actor.state_dict()}
        state.update(unstacked(qf.state_dict(), "qf1", "qf2"))  # each critic as a QNetwork
        state.update(unstacked(qf_target.state_dict(), "qf1_target", "qf2_target"))
        return {**state, **online_entries(outputs, model, inputs)}  # ALH: model

    losses, hyp_losses = {}, {}  # ALH
    for global_step in run.steps():
        if args.normalize_obs and global_step == args.learning_starts:  # the warm-up's, from now on
            obs = fit_obs_normalization(inputs.obs, rb, obs, run.dir, run.say)
        s_obs, h_obs = split_observation(obs, obs_dim)  # ALH: [s, h'] (h' empty without hypotheses)
        # ALGO LOGIC: put action logic here
        if global_step < args.learning_starts:
            actions = np.array([envs.single_action_space.sample() for _ in range(envs.num_envs)])
            if args.bias_scheme:  # zero warm-up actions
                actions = np.zeros_like(actions)
        else:
            with torch.no_grad():
                h = acting_h(args, model, h_obs, outputs.last_h, device)  # ALH: h' or h_0
                actions = actor(torch.Tensor(s_obs).to(device), h)  # ALH: h
                if not args.bias_scheme:
                    actions += torch.normal(0, actor.action_scale * args.exploration_noise)
                actions = actions.cpu().numpy().clip(low, high)

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        run.log_episodes(infos, global_step)

        # TRY NOT TO MODIFY: save data to replay buffer; the true final observation on episode end
        real_next_obs = next_obs.copy()
        for i in np.flatnonzero(infos.get("_final_obs", [])):
            real_next_obs[i] = infos["final_obs"][i]
        dones = terminations | truncations if args.truncation_as_terminal else terminations
        real_next_s = split_observation(real_next_obs, obs_dim)[0]  # ALH: s of [s, h']
        rb.add(obs=s_obs, next_obs=real_next_s, actions=actions, rewards=rewards, dones=dones)
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step >= args.learning_starts:
            data = rb.sample(args.batch_size)
            s, a, r = data["obs"], data["actions"], data["rewards"]
            h = None  # ALH
            if model is not None:  # ALH: the weak-model step, then one localized h per sample
                s_m = s if inputs.hypothesis is None else inputs.hypothesis(s)  # ALH: M's states
                if global_step % args.delta_mem == 0:  # ALH
                    hyp_losses = model.weak_model_update(s_m, a, r)  # ALH
                indices = model.localization_indices(args.batch_size, b_mini)  # ALH
                h = model.localized(  # ALH
                    s_m, a, r, b_mini, indices, args.detach, args.localization
                )
            with torch.no_grad():
                h_next = None if h is None else h.detach()  # ALH: h'_i serves s_i and s'_i
                clipped_noise = (torch.randn_like(a) * args.policy_noise).clamp(
                    -args.noise_clip, args.noise_clip
                ) * target_actor.action_scale
                next_state_actions = target_actor(data["next_obs"], h_next) + clipped_noise  # ALH
                next_state_actions = next_state_actions.clamp(bounds[0], bounds[1])
                # min(Q1', Q2')(s', a', h), both target critics at once
                q_next = qf_target(data["next_obs"], next_state_actions, h_next)  # ALH: h
                next_q_value = r + (1 - data["dones"]) * args.gamma * q_next.amin(0)

            qf_a_values = qf(s, a, h)  # ALH: (2, B, 1), Q1 and Q2
            next_q_values = next_q_value.expand_as(qf_a_values)
            qf_loss = 2 * F.mse_loss(qf_a_values, next_q_values)  # qf1_loss + qf2_loss at once

            # optimize the model
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()

            if global_step % args.policy_frequency == 0:
                if args.hypothesis and not args.detach:  # ALH: the critic step changed M: h' again
                    h = model.localized(s_m, a, r, b_mini, indices, False, args.localization)  # ALH
                qf.requires_grad_(False)  # the actor step needs no gradient of the critics' weights
                actor_loss = -qf.q(0, s, actor(s, h), h).mean()  # ALH: h
                actor_optimizer.zero_grad()
                actor_loss.backward()
                actor_optimizer.step()
                qf.requires_grad_(True)

                # update the target network
                with torch.no_grad():
                    torch._foreach_lerp_(targets, online, args.tau)
                losses["actor_loss"] = actor_loss.detach()

            losses["qf_loss"] = qf_loss.detach() / 2.0
            if (global_step + 1) % args.log_frequency == 0:
                errors = F.mse_loss(qf_a_values.detach(), next_q_values, reduction="none")
                qf1_loss, qf2_loss = errors.mean(dim=(1, 2))
                qf1_values = qf_a_values[0].detach().mean()
                losses.update(qf1_loss=qf1_loss, qf2_loss=qf2_loss, qf1_values=qf1_values)
                run.log_losses(losses, global_step, hyp_losses)  # ALH: hyp_losses

        if run.evaluation_due(global_step):
            step = global_step + 1
            seed, capture = args.seed + 100_000 + step, args.save_eval_states
            returns, episodes, last_h = evaluate(actor, model, args, seed, inputs, capture)  # ALH
            run.record_evaluation(step, returns)
            critics = [partial(qf.q, 0), partial(qf.q, 1)]  # min(Q1, Q2) of QNetworks' arithmetic
            value_of = partial(value_reader, critics, device=device, scaling=inputs.obs)
            outputs.record(step, episodes, last_h, value_of)  # ALH: last_h

        if run.checkpoint_due(global_step):
            state = {**networks(), **online_checkpoint(obs, envs, rb, model, outputs)}  # ALH: model
            state.update(q_optimizer=q_optimizer.state_dict())
            state.update(actor_optimizer=actor_optimizer.state_dict())
            run.save_checkpoint(global_step + 1, state, device, {**losses, **hyp_losses})  # ALH

    run.finish(networks())
    envs.close()
    return run.eval_rows


def load_model(path, device=None, **flags):
    """A model file with the networks of its flags: --evaluate-model's and experiments' door."""
    f = ModelFile(path, Args, "td3_alh", "TD3", device, **flags)
    dims = f.obs_dim, f.action_space.shape[0], f.h_dim  # ALH: f.h_dim
    qf1, qf2 = QNetwork(*dims, f.args.hidden_dim), QNetwork(*dims, f.args.hidden_dim)
    actor = Actor(f.obs_dim, f.action_space, f.h_dim, f.args.hidden_dim)  # ALH: f.h_dim
    return f.load(actor=actor, qf1=qf1, qf2=qf2)


def evaluate_model(args: Args):
    """--evaluate-model: the file's actor, built from its own flags, over --eval-episodes."""
    flags = evaluation_flags(args)  # refuses the flags the model file holds
    check_args(args)
    f = load_model(args.evaluate_model, **flags)
    return f.report(evaluate(f.actor, f.model, f.args, args.seed + 200_000, f.inputs)[0])  # ALH


if __name__ == "__main__":
    with one_sentence_errors("td3_alh"):
        args = parse_command_line(Args, "td3_alh")  # --resume PATH alone: the checkpoint's flags
        (evaluate_model if args.evaluate_model else main)(args)
