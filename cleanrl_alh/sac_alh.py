# SAC with hypotheses (ALH, ICML 2024; not in the paper: docs/sac.md has the choices) in the shape
# of CleanRL's sac_continuous_action.py: ALH-g by default, ALH-a: --adaptive, SAC: --no-hypothesis.
# `grep -n "# ALH"` lists ALH's lines.
import math
import os
import random
import time
from dataclasses import dataclass
from functools import partial

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from alh_wrappers import HypothesisObservationWrapper, split_observation
from cleanrl_alh.plumbing.checkpoints import online_checkpoint, resume_training
from cleanrl_alh.plumbing.checks import check_online_args
from cleanrl_alh.plumbing.command_line import one_sentence_errors, parse_command_line
from cleanrl_alh.plumbing.env_ids import check_env_spaces
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.eval_outputs import EvalOutputs
from cleanrl_alh.plumbing.evaluation import evaluate_actor, value_reader
from cleanrl_alh.plumbing.hypotheses import HypothesisArgs, acting_h, hypothesis_source, mini_batch_size
from cleanrl_alh.plumbing.model_files import ModelFile, evaluation_flags, online_entries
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
    buffer_size: int = int(1e6)
    """the replay memory buffer size"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient (default: 0.005)"""
    batch_size: int = 256
    """the batch size of sample from the reply memory"""
    learning_starts: int = 5000
    """timestep to start learning"""
    policy_lr: float = 3e-4
    """the learning rate of the policy network optimizer"""
    q_lr: float = 1e-3
    """the learning rate of the Q network optimizer (and of log_alpha's)"""
    policy_frequency: int = 2
    """the frequency of training policy (delayed): each delayed update is that many actor steps"""
    target_network_frequency: int = 1
    """the frequency of updates for the target networks"""
    alpha: float = 0.2
    """Entropy regularization coefficient (used with --no-autotune)"""
    autotune: bool = True
    """automatic tuning of the entropy coefficient (target entropy -|A|)"""
    truncation_as_terminal: bool = False
    """treat time-limit truncation as terminal (the authors' setting); default: bootstrap"""
    hidden_dim: int = 256
    """width of the actor's and the soft Q networks' two hidden layers"""
    scale_bounded_obs: bool = True
    """map bounded dimensions onto [-1, 1]; --no-scale-bounded-obs: raw, as CleanRL (docs/sac.md)"""

    # ALH specific arguments (beside HypothesisArgs')
    adaptive: bool = False
    """collect training data with the adaptive h' (ALH-a); default: with the live h_0 (ALH-g)"""
    bias_scheme: bool = False
    """MultiNormEnv: training starts in U(200, 260), zero warm-up actions (then the policy's)"""


# Each numeric flag's rule, checked before anything is built.
NUMERIC_RULES = {
    **ONLINE_RULES,
    "alpha": (non_negative, "a finite non-negative number"),
    **dict.fromkeys(["policy_lr", "q_lr", "policy_frequency"], (positive, "positive")),
    "target_network_frequency": (positive, "positive"),
}


def check_args(args: Args) -> None:
    check_online_args(args, NUMERIC_RULES)
    if args.autotune and args.alpha != Args.alpha:
        raise ConfigError(f"--alpha {args.alpha} is not used with --autotune (the default), which learns "
                          "alpha from 1; add --no-autotune to fix it.")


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
class SoftQNetwork(nn.Module):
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


LOG_STD_MAX = 2
LOG_STD_MIN = -5
LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


class Actor(nn.Module):
    def __init__(self, obs_dim, action_space, hypothesis_dim=0, hidden_dim=256):  # ALH: d_H
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + hypothesis_dim, hidden_dim)  # ALH: [s, h]
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc_mean = nn.Linear(hidden_dim, action_space.shape[0])
        self.fc_logstd = nn.Linear(hidden_dim, action_space.shape[0])
        # action rescaling
        action_scale = (action_space.high - action_space.low) / 2.0
        self.register_buffer("action_scale", torch.tensor(action_scale, dtype=torch.float32))
        action_bias = (action_space.high + action_space.low) / 2.0
        self.register_buffer("action_bias", torch.tensor(action_bias, dtype=torch.float32))

    def forward(self, x, h=None):  # ALH: h
        x = x if h is None else torch.cat([x, h], 1)  # ALH
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        mean = self.fc_mean(x)
        log_std = torch.tanh(self.fc_logstd(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)  # From SpinUp
        return mean, log_std

    def get_action(self, x, h=None):  # ALH: h
        mean, log_std = self(x, h)  # ALH
        noise = torch.randn_like(mean)
        x_t = mean + log_std.exp() * noise  # for reparameterization trick (mean + std * N(0,1))
        y_t = torch.tanh(x_t)
        action = y_t * self.action_scale + self.action_bias
        # Normal(mean, std).log_prob(x_t) written out (torch.distributions syncs)
        log_prob = -0.5 * noise.pow(2) - log_std - LOG_SQRT_2PI
        # Enforcing Action Bound
        log_prob = log_prob - torch.log(self.action_scale * (1 - y_t.pow(2)) + 1e-6)
        return action, log_prob.sum(1, keepdim=True)

    def deterministic_action(self, x, h=None):  # ALH: h
        """tanh of the mean, rescaled: the evaluation's action."""
        mean, _ = self(x, h)  # ALH
        return torch.tanh(mean) * self.action_scale + self.action_bias


def evaluate(actor, model, args, seed, inputs, capture_states=False):  # ALH: model
    """(returns, episodes, last h') of deterministic episodes (tanh of the mean); h' starts at h_0
    in each episode (the first only, with --authors-rollout) and adapts unless --no-adaptation."""
    adaptive, reset_h = args.adaptation, not args.authors_rollout  # ALH
    env = make_env(args.env_id, seed, 0, False, "", inputs, model, adaptive, reset_h)()  # ALH
    device = actor.action_scale.device
    act, n = actor.deterministic_action, args.eval_episodes
    return evaluate_actor(env, actor, device, n, seed, inputs, capture_states, act, clip=False)


def main(args: Args):
    check_args(args)
    obs_space, action_space = check_env_spaces(args.env_id, "SAC", args.bias_scheme)
    run = Run(args, "sac_alh", f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}")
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

    model = hypothesis_source(args, obs_dim, action_dim, device)  # ALH: M, phi and h_0

    # env setup: SAME_STEP autoreset, so that a step is one transition and episodes end in final_obs
    envs = gym.vector.SyncVectorEnv(
        [make_env(args.env_id, args.seed, 0, args.capture_video, run.dir, inputs, model, args.adaptive)],  # ALH
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )

    h_dim = args.hypothesis_dim if args.hypothesis else 0  # ALH
    actor = Actor(obs_dim, action_space, h_dim, args.hidden_dim).to(device)  # ALH
    qf1 = SoftQNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
    qf2 = SoftQNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
    Actor(obs_dim, action_space, h_dim, args.hidden_dim)  # ALH: as the published runs drew
    qf1_target = SoftQNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
    qf2_target = SoftQNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    nets = dict(actor=actor, qf1=qf1, qf2=qf2, qf1_target=qf1_target, qf2_target=qf2_target)
    # ALH: the --no-detach ablation: the actor's and the critics' losses also train M's encoder
    encoder = list(model.encoder.parameters()) if args.hypothesis and not args.detach else []  # ALH
    q_params = list(qf1.parameters()) + list(qf2.parameters()) + encoder  # ALH: encoder
    q_optimizer = torch.optim.Adam(q_params, lr=args.q_lr, fused=True)  # fused: +16% on CPU
    actor_params = list(actor.parameters()) + encoder  # ALH: encoder
    actor_optimizer = torch.optim.Adam(actor_params, lr=args.policy_lr, fused=True)
    online = list(qf1.parameters()) + list(qf2.parameters())
    targets = list(qf1_target.parameters()) + list(qf2_target.parameters())

    # Automatic entropy tuning
    if args.autotune:
        target_entropy = -float(np.prod(envs.single_action_space.shape))
        log_alpha = torch.zeros(1, requires_grad=True, device=device)
        alpha = log_alpha.detach().exp()
        a_optimizer = torch.optim.Adam([log_alpha], lr=args.q_lr, fused=True)
    else:
        alpha = torch.full((1,), args.alpha, device=device)

    rb = ReplayBuffer(args.buffer_size, obs_dim, action_dim, device)
    b_mini = mini_batch_size(args.batch_size, args.mini_batch_size)  # ALH

    if (saved := run.checkpoint) is not None:
        for name, net in dict(nets, q_optimizer=q_optimizer, actor_optimizer=actor_optimizer).items():
            net.load_state_dict(saved[name])
        if args.autotune:
            with torch.no_grad():
                log_alpha.copy_(saved["log_alpha"])
            a_optimizer.load_state_dict(saved["a_optimizer"])
            alpha = log_alpha.detach().exp()
        envs, obs = resume_training(saved, envs, rb, model, device, inputs)  # ALH: model
    else:
        # TRY NOT TO MODIFY: start the game
        obs, _ = envs.reset(seed=args.seed)

    def networks():
        """What the model file holds: the networks, log_alpha, M and the last evaluation's h'."""
        state = {name: net.state_dict() for name, net in nets.items()}
        if args.autotune:
            state["log_alpha"] = log_alpha.detach().cpu()
        return {**state, **online_entries(outputs, model, inputs)}  # ALH: model

    losses, hyp_losses = {}, {}  # ALH
    for global_step in run.steps():
        if args.normalize_obs and global_step == args.learning_starts:  # from now on, the warm-up's
            obs = fit_obs_normalization(inputs.obs, rb, obs, run.dir, run.say)
        s_obs, h_obs = split_observation(obs, obs_dim)  # ALH: [s, h'] (h' empty without hypotheses)
        # ALGO LOGIC: put action logic here
        if global_step < args.learning_starts:
            actions = np.array([envs.single_action_space.sample() for _ in range(envs.num_envs)])
            if args.bias_scheme:  # zero warm-up actions
                actions = np.zeros_like(actions)
        else:  # the policy's samples, under the bias scheme too
            with torch.no_grad():
                h = acting_h(args, model, h_obs, outputs.last_h, device)  # ALH: h' or h_0
                actions, _ = actor.get_action(torch.Tensor(s_obs).to(device), h)  # ALH: h
                actions = actions.cpu().numpy()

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
                next_state_actions, next_state_log_pi = actor.get_action(  # ALH: h_next
                    data["next_obs"], h_next
                )
                qf1_next_target = qf1_target(data["next_obs"], next_state_actions, h_next)  # ALH: h
                qf2_next_target = qf2_target(data["next_obs"], next_state_actions, h_next)  # ALH: h
                min_qf_next_target = torch.min(qf1_next_target, qf2_next_target)
                min_qf_next_target = min_qf_next_target - alpha * next_state_log_pi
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

            if global_step % args.policy_frequency == 0:  # TD 3 Delayed update support
                qf1.requires_grad_(False)  # no gradient of the critics' weights
                qf2.requires_grad_(False)
                for _ in range(args.policy_frequency):  # compensate for the delay: that many steps
                    if args.hypothesis and not args.detach:  # ALH: the last step changed M
                        h = model.localized(s_m, a, r, b_mini, indices, False, args.localization)  # ALH
                    pi, log_pi = actor.get_action(s, h)  # ALH: h
                    min_qf_pi = torch.min(qf1(s, pi, h), qf2(s, pi, h))  # ALH: h
                    actor_loss = ((alpha * log_pi) - min_qf_pi).mean()
                    actor_optimizer.zero_grad()
                    actor_loss.backward()
                    actor_optimizer.step()

                    if args.autotune:
                        with torch.no_grad():
                            _, log_pi = actor.get_action(s, h)  # ALH: h
                        alpha_loss = (-log_alpha.exp() * (log_pi + target_entropy)).mean()
                        a_optimizer.zero_grad()
                        alpha_loss.backward()
                        a_optimizer.step()
                        alpha = log_alpha.detach().exp()
                        losses["alpha_loss"] = alpha_loss.detach()
                qf1.requires_grad_(True)
                qf2.requires_grad_(True)
                losses["actor_loss"] = actor_loss.detach()

            # update the target networks
            if global_step % args.target_network_frequency == 0:
                with torch.no_grad():
                    torch._foreach_lerp_(targets, online, args.tau)

            losses.update(qf1_loss=qf1_loss.detach(), qf2_loss=qf2_loss.detach())
            losses["qf_loss"] = qf_loss.detach() / 2.0
            if (global_step + 1) % args.log_frequency == 0:
                qf1_values, qf2_values = qf1_a_values.detach().mean(), qf2_a_values.detach().mean()
                losses.update(qf1_values=qf1_values, qf2_values=qf2_values, alpha=alpha)
                run.log_losses(losses, global_step, hyp_losses)  # ALH: hyp_losses

        if run.evaluation_due(global_step):
            step = global_step + 1
            seed, capture = args.seed + 100_000 + step, args.save_eval_states
            returns, episodes, last_h = evaluate(actor, model, args, seed, inputs, capture)  # ALH
            run.record_evaluation(step, returns)
            value_of = partial(value_reader, [qf1, qf2], device=device, scaling=inputs.obs)
            outputs.record(step, episodes, last_h, value_of)  # ALH: last_h

        if run.checkpoint_due(global_step):
            state = {**networks(), **online_checkpoint(obs, envs, rb, model, outputs)}  # ALH: model
            state.update(q_optimizer=q_optimizer.state_dict())
            state.update(actor_optimizer=actor_optimizer.state_dict())
            if args.autotune:
                state["a_optimizer"] = a_optimizer.state_dict()
            run.save_checkpoint(global_step + 1, state, device, {**losses, **hyp_losses})  # ALH

    run.finish(networks())
    envs.close()
    return run.eval_rows


def load_model(path, device=None, **flags):
    """A model file with the networks of its flags: --evaluate-model's and experiments' door."""
    f = ModelFile(path, Args, "sac_alh", "SAC", device, **flags)
    dims = f.obs_dim, f.action_space.shape[0], f.h_dim  # ALH: f.h_dim
    qf1, qf2 = SoftQNetwork(*dims, f.args.hidden_dim), SoftQNetwork(*dims, f.args.hidden_dim)
    actor = Actor(f.obs_dim, f.action_space, f.h_dim, f.args.hidden_dim)  # ALH: f.h_dim
    return f.load(actor=actor, qf1=qf1, qf2=qf2)


def evaluate_model(args: Args):
    """--evaluate-model: the file's actor, built from the file's own flags, over --eval-episodes."""
    flags = evaluation_flags(args)  # refuses the flags the model file holds
    check_args(args)
    f = load_model(args.evaluate_model, **flags)
    return f.report(evaluate(f.actor, f.model, f.args, args.seed + 200_000, f.inputs)[0])  # ALH


if __name__ == "__main__":
    with one_sentence_errors("sac_alh"):
        args = parse_command_line(Args, "sac_alh")  # --resume PATH alone: the checkpoint's flags
        (evaluate_model if args.evaluate_model else main)(args)
