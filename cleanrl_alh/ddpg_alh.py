# DDPG with hypotheses (ALH, ICML 2024) in the shape of CleanRL's ddpg_continuous_action.py: ALH-g
# by default, ALH-a: --adaptive, DDPG: --no-hypothesis. `grep -n "# ALH"` lists ALH's lines.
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
    exploration_noise: float = 0.1
    """the scale of exploration noise"""
    learning_starts: int = 25000
    """timestep to start learning"""
    policy_frequency: int = 2
    """the frequency of training policy (delayed)"""
    truncation_as_terminal: bool = False
    """treat time-limit truncation as terminal (the authors' setting); default: bootstrap"""
    hidden_dim: int = 256
    """width of the actor's and the critic's two hidden layers (the authors' case study: 64)"""

    # ALH specific arguments (beside HypothesisArgs')
    adaptive: bool = False
    """collect training data with the adaptive h' (ALH-a); default: with the live h_0 (ALH-g)"""
    bias_scheme: bool = False
    """MultiNormEnv: training starts in U(200, 260), zero warm-up actions, no exploration noise"""


# Each numeric flag's rule, checked before anything is built.
NUMERIC_RULES = {
    **ONLINE_RULES,
    "learning_rate": (positive, "positive"),
    "exploration_noise": (non_negative, "non-negative"),
    "policy_frequency": (positive, "positive"),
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
    episode (in the first only, with --authors-rollout) and adapts unless --no-adaptation."""
    adaptive, reset_h = args.adaptation, not args.authors_rollout  # ALH
    env = make_env(args.env_id, seed, 0, False, "", inputs, model, adaptive, reset_h)()  # ALH
    device = actor.action_scale.device
    return evaluate_actor(env, actor, device, args.eval_episodes, seed, inputs, capture_states)


def main(args: Args):
    check_args(args)
    obs_space, action_space = check_env_spaces(args.env_id, "DDPG", args.bias_scheme)
    run = Run(args, "ddpg_alh", f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}")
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
    low, high = envs.single_action_space.low, envs.single_action_space.high

    h_dim = args.hypothesis_dim if args.hypothesis else 0  # ALH
    actor = Actor(obs_dim, action_space, h_dim, args.hidden_dim).to(device)  # ALH
    qf1 = QNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
    target_actor = Actor(obs_dim, action_space, h_dim, args.hidden_dim).to(device)  # ALH
    qf1_target = QNetwork(obs_dim, action_dim, h_dim, args.hidden_dim).to(device)  # ALH
    target_actor.load_state_dict(actor.state_dict())
    qf1_target.load_state_dict(qf1.state_dict())
    nets = dict(actor=actor, qf1=qf1, target_actor=target_actor, qf1_target=qf1_target)
    # ALH: the --no-detach ablation: the actor's and the critic's losses also train M's encoder
    encoder = list(model.encoder.parameters()) if args.hypothesis and not args.detach else []  # ALH
    q_params, actor_params = list(qf1.parameters()) + encoder, list(actor.parameters()) + encoder  # ALH
    q_optimizer = torch.optim.Adam(q_params, lr=args.learning_rate, fused=True)  # fused: +16% on CPU
    actor_optimizer = torch.optim.Adam(actor_params, lr=args.learning_rate, fused=True)
    online = list(qf1.parameters()) + list(actor.parameters())
    targets = list(qf1_target.parameters()) + list(target_actor.parameters())

    rb = ReplayBuffer(args.buffer_size, obs_dim, action_dim, device)
    b_mini = mini_batch_size(args.batch_size, args.mini_batch_size)  # ALH

    if (saved := run.checkpoint) is not None:
        for name, net in dict(nets, q_optimizer=q_optimizer, actor_optimizer=actor_optimizer).items():
            net.load_state_dict(saved[name])
        envs, obs = resume_training(saved, envs, rb, model, device, inputs)  # ALH: model
    else:
        # TRY NOT TO MODIFY: start the game
        obs, _ = envs.reset(seed=args.seed)

    def networks():
        """What the model file holds: the networks, M and the last evaluation's h'."""
        state = {name: net.state_dict() for name, net in nets.items()}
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
                next_state_actions = target_actor(data["next_obs"], h_next)  # ALH: DDPG: no noise
                qf1_next_target = qf1_target(data["next_obs"], next_state_actions, h_next)  # ALH: h
                next_q_value = r + (1 - data["dones"]) * args.gamma * qf1_next_target

            qf1_a_values = qf1(s, a, h)  # ALH: h
            qf1_loss = F.mse_loss(qf1_a_values, next_q_value)

            # optimize the model
            q_optimizer.zero_grad()
            qf1_loss.backward()
            q_optimizer.step()

            if global_step % args.policy_frequency == 0:
                if args.hypothesis and not args.detach:  # ALH: the critic step changed M: h' again
                    h = model.localized(s_m, a, r, b_mini, indices, False, args.localization)  # ALH
                qf1.requires_grad_(False)  # the actor step needs no gradient of its weights
                actor_loss = -qf1(s, actor(s, h), h).mean()  # ALH: h
                actor_optimizer.zero_grad()
                actor_loss.backward()
                actor_optimizer.step()
                qf1.requires_grad_(True)

                # update the target network
                with torch.no_grad():
                    torch._foreach_lerp_(targets, online, args.tau)
                losses["actor_loss"] = actor_loss.detach()

            losses["qf1_loss"] = qf1_loss.detach()
            if (global_step + 1) % args.log_frequency == 0:
                losses["qf1_values"] = qf1_a_values.detach().mean()
                run.log_losses(losses, global_step, hyp_losses)  # ALH: hyp_losses

        if run.evaluation_due(global_step):
            step = global_step + 1
            seed, capture = args.seed + 100_000 + step, args.save_eval_states
            returns, episodes, last_h = evaluate(actor, model, args, seed, inputs, capture)  # ALH
            run.record_evaluation(step, returns)
            value_of = partial(value_reader, [qf1], device=device, scaling=inputs.obs)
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
    f = ModelFile(path, Args, "ddpg_alh", "DDPG", device, **flags)
    qf1 = QNetwork(f.obs_dim, f.action_space.shape[0], f.h_dim, f.args.hidden_dim)  # ALH: f.h_dim
    actor = Actor(f.obs_dim, f.action_space, f.h_dim, f.args.hidden_dim)  # ALH: f.h_dim
    return f.load(actor=actor, qf1=qf1)


def evaluate_model(args: Args):
    """--evaluate-model: the file's actor, built from the file's own flags, over --eval-episodes."""
    flags = evaluation_flags(args)  # refuses the flags the model file holds
    check_args(args)
    f = load_model(args.evaluate_model, **flags)
    return f.report(evaluate(f.actor, f.model, f.args, args.seed + 200_000, f.inputs)[0])  # ALH


if __name__ == "__main__":
    with one_sentence_errors("ddpg_alh"):
        args = parse_command_line(Args, "ddpg_alh")  # --resume PATH alone: the checkpoint's flags
        (evaluate_model if args.evaluate_model else main)(args)
