# TD3 augmented with hypotheses (ALH, "Augmenting Decision with Hypothesis in RL", ICML 2024), in the style of
# CleanRL's td3_continuous_action.py. ALH-g: --hypothesis (default); ALH-a: --adaptive; plain TD3: --no-hypothesis.
# Hypotheses live in alh_wrappers, the run plumbing in cleanrl_alh/plumbing, the algorithm here; `grep -n "# ALH"`
# lists every line that exists for hypotheses.
import os
import random
import time
from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from alh_wrappers import HypothesisModel, HypothesisObservationWrapper, split_observation
from alh_wrappers.stand_in import FOLDED, bias_step_factor, fold_into_bias, stand_in_hypothesis
from cleanrl_alh.plumbing.checkpoints import hypothesis_checkpoint, resume_training, snapshot_envs
from cleanrl_alh.plumbing.checks import check_model_evaluation, check_online_args, mini_batch_size
from cleanrl_alh.plumbing.command_line import one_sentence_errors, parse_command_line
from cleanrl_alh.plumbing.env_ids import bias_scheme_eval_options, bias_scheme_kwargs, check_env_spaces
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.eval_outputs import EvalOutputs
from cleanrl_alh.plumbing.evaluation import ModelFile, evaluate_actor, training_device, value_reader
from cleanrl_alh.plumbing.files import check_finite
from cleanrl_alh.plumbing.obs_maps import fit_obs_normalization, hypothesis_input, obs_map
from cleanrl_alh.plumbing.replay_buffer import ReplayBuffer
from cleanrl_alh.plumbing.rules import ONLINE_RULES, non_negative, positive
from cleanrl_alh.plumbing.run import Run
from cleanrl_alh.plumbing.run_args import RunArgs


@dataclass
class Args(RunArgs):
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    capture_video: bool = False
    """whether to capture videos of the agent performances (check out `runs/{run_name}/videos`)"""
    save_model: bool = False
    """whether to save the model (actor, critics, targets, hypothesis model) into `runs/{run_name}`"""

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
    """treat time-limit truncation as terminal (the authors' setting); default: bootstrap through it"""
    hidden_dim: int = 256
    """width of the two hidden layers of the actor and the critics (the authors' case study: 64)"""
    scale_bounded_obs: bool = False
    """map each dimension with finite Box bounds onto [-1, 1] for buffer, networks and M (off: the env's states)"""
    normalize_obs: bool = False
    """standardise each dimension by the random warm-up's mean and std, fixed when training starts (docs/usage.md)"""
    hypothesis_input_scale: Literal["same", "raw", "scaled"] = "same"
    """the states M reads: 'same' as the networks, 'raw' the env's, 'scaled' their --scale-bounded-obs map"""

    # ALH specific arguments
    hypothesis: bool = True
    """augment actor and critics with hypotheses (ALH); --no-hypothesis is plain TD3"""
    adaptive: bool = False
    """collect training data with the adaptive h' (ALH-a); default: with the live h_0 (ALH-g)"""
    detach: bool = True
    """hypotheses fed to actor and critics carry no gradient; --no-detach is the ablation"""
    localization: bool = True
    """one localized hypothesis per batch sample; --no-localization: one M(o) per batch (ablation)"""
    adaptation: bool = True
    """evaluation adapts h' after every step; --no-adaptation keeps h_0 fixed (ablation)"""
    authors_rollout: bool = False
    """the authors' rollout: ALH-g collects with the last evaluation's h'; evaluation resets h' once, not per episode"""
    hypothesis_dim: int = 64
    """size d_H of a hypothesis"""
    hypothesis_hidden_dim: int = 256
    """width H of the encoder M and the denoiser phi (the paper: 256 on MuJoCo, 64 on MultiNormEnv)"""
    hypothesis_learning_rate: float = 3e-4
    """Adam learning rate of M and phi"""
    h0_learning_rate: float = 3e-4
    """Adam learning rate of the global hypothesis h_0"""
    delta_mem: int = 10
    """one weak-model update every delta_mem agent updates"""
    mini_batch_size: int | None = None
    """B_mini, size of each localized multiset (default: batch_size // 2)"""
    sigma: float = 1.0
    """weight of the diversity term of the weak-model loss"""
    hypothesis_noise_scale: float = 0.2
    """denoising noise std, as a fraction of each dimension's range within the set"""
    hypothesis_distance: Literal["mse", "l2"] = "mse"
    """D(o, h): 'mse' (the authors' code) or 'l2' (the paper's Eq. 4)"""
    stand_in_hypothesis: Literal["none", "zero", "constant", "start-only", "bias-step"] = "none"
    """plain TD3 (--no-hypothesis) given ALH's input width, fed 'zero' (h = 0) or 'constant' (one random unit h from
    --seed at every call); 'start-only': plain width, started as 'constant' (W_h h folded into the first biases);
    'bias-step': start-only, those biases' learning rate times 1 + sum |h_i| (the controls of docs/case_study.md)"""
    bias_scheme: bool = False
    """MultiNormEnv: training starts in U(200, 260), zero warm-up actions, no exploration noise; evaluation U(0, 600)"""

    # Evaluation, outputs and checkpoints
    eval_frequency: int = 5000
    """evaluate the policy every this many steps"""
    save_eval_states: bool = False
    """store the states visited by evaluation episodes in `runs/{run_name}/eval_states.npz`"""
    save_value_curves: bool = False
    """MultiNormEnv: each evaluation's value curve over s' in [0, 600] (ALH: at its last h'), in value_curves.npz"""
    evaluate_model: str | None = None
    """only evaluate this model file (written by --save-model) for --eval-episodes episodes, then exit"""


# Every numeric flag and what it must be, checked before anything is built (a test walks them all).
NUMERIC_RULES = {**ONLINE_RULES, "learning_rate": (positive, "positive"), "policy_frequency": (positive, "positive"),
                 **dict.fromkeys(("policy_noise", "exploration_noise", "noise_clip"), (non_negative, "non-negative"))}


def check_args(args: Args) -> None:
    check_online_args(args, NUMERIC_RULES)
    if args.hypothesis and args.stand_in_hypothesis != "none":  # ALH
        raise ConfigError("--stand-in-hypothesis is a control for plain TD3: add --no-hypothesis, or drop it.")


def make_env(env_id, seed, idx, capture_video, run_dir, model=None, adaptive=False, env_kwargs=None,  # ALH: model
             reset_hypothesis=True, scaling=None, hypothesis_input=None):  # ALH
    def thunk():
        kwargs = dict(env_kwargs or {})
        if capture_video and idx == 0:
            kwargs["render_mode"] = "rgb_array"
        env = gym.make(env_id, **kwargs)
        if scaling is not None:  # --scale-bounded-obs, --normalize-obs: the buffer and the networks see these
            env = scaling.wrap(env)
        if capture_video and idx == 0:
            env = gym.wrappers.RecordVideo(env, os.path.join(run_dir, "videos"))
        env = gym.wrappers.RecordEpisodeStatistics(env)
        if model is not None:  # ALH: observations become [s, h'], h' adapting after every step
            env = HypothesisObservationWrapper(env, model, adaptive=adaptive, reset_hypothesis=reset_hypothesis,  # ALH
                                               hypothesis_input=hypothesis_input)  # ALH
        env.action_space.seed(seed)
        return env

    return thunk


# ALGO LOGIC: initialize agent here:
def with_stand_in(h, stand_in, x):  # ALH: h, or where none is given the --stand-in-hypothesis buffer for each row
    return stand_in.expand(len(x), -1) if h is None and stand_in is not None else h  # ALH


class QNetwork(nn.Module):
    """One critic. Training holds both critics in a TwinQNetwork; model files store each critic in this layout."""

    def __init__(self, obs_dim, action_dim, hypothesis_dim=0, hidden_dim=256, stand_in=None):  # ALH: d_H
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + hypothesis_dim + action_dim, hidden_dim)  # ALH: [s, h, a]
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc3 = nn.Linear(hidden_dim, 1)
        self.register_buffer("stand_in", stand_in)  # --stand-in-hypothesis: the h read when none is given

    def forward(self, x, a, h=None):  # ALH: h
        h = with_stand_in(h, self.stand_in, x)  # ALH
        x = torch.cat([x, a] if h is None else [x, h, a], 1)  # ALH
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return self.fc3(x)


class TwinQNetwork(nn.Module):
    """TD3's critics Q1 and Q2, two QNetworks initialised on their own, weights stacked (index 0: Q1) so that one
    batched matmul per layer gives both values, shape (2, B, 1); model files hold each in QNetwork's layout."""

    KEYS = ("fc1.weight", "fc1.bias", "fc2.weight", "fc2.bias", "fc3.weight", "fc3.bias")  # QNetwork's state dict

    def __init__(self, obs_dim, action_dim, hypothesis_dim=0, hidden_dim=256, stand_in=None):  # ALH: d_H
        super().__init__()
        critics = [QNetwork(obs_dim, action_dim, hypothesis_dim, hidden_dim).state_dict() for _ in range(2)]  # ALH
        for key in self.KEYS:  # Q1's, then Q2's initial weights: two QNetworks' random stream
            self.register_parameter(key.replace(".", "_"), nn.Parameter(torch.stack([q[key] for q in critics])))
        self.register_buffer("stand_in", stand_in)  # --stand-in-hypothesis: the h read when none is given

    def inputs(self, x, a, h):  # ALH: h
        h = with_stand_in(h, self.stand_in, x)  # ALH
        return torch.cat([x, a] if h is None else [x, h, a], 1)  # ALH

    def forward(self, x, a, h=None):  # ALH: h
        x = self.inputs(x, a, h)  # ALH
        x = x.expand(2, *x.shape)  # both critics read the same input
        x = F.relu(torch.baddbmm(self.fc1_bias.unsqueeze(1), x, self.fc1_weight.transpose(1, 2)))
        x = F.relu(torch.baddbmm(self.fc2_bias.unsqueeze(1), x, self.fc2_weight.transpose(1, 2)))
        return torch.baddbmm(self.fc3_bias.unsqueeze(1), x, self.fc3_weight.transpose(1, 2))

    def critic(self, i, x, a, h=None):  # ALH: h
        """Q_i+1 alone (i = 0: Q1, i = 1: Q2), the QNetwork of that critic's weights."""
        x = self.inputs(x, a, h)  # ALH
        x = F.relu(F.linear(x, self.fc1_weight[i], self.fc1_bias[i]))
        x = F.relu(F.linear(x, self.fc2_weight[i], self.fc2_bias[i]))
        return F.linear(x, self.fc3_weight[i], self.fc3_bias[i])

    def q1(self, x, a, h=None):  # ALH: h
        return self.critic(0, x, a, h)  # ALH

    def q2(self, x, a, h=None):  # ALH: h
        return self.critic(1, x, a, h)  # ALH

    def critic_state_dicts(self):
        """(Q1's, Q2's) state dicts in QNetwork's layout."""
        stand_in = {} if self.stand_in is None else {"stand_in": self.stand_in.clone()}
        return tuple({**{key: getattr(self, key.replace(".", "_"))[i].detach().clone() for key in self.KEYS},
                      **stand_in} for i in (0, 1))

    def load_critic_state_dicts(self, qf1_state, qf2_state):
        with torch.no_grad():
            for key in self.KEYS:
                getattr(self, key.replace(".", "_")).copy_(torch.stack([qf1_state[key], qf2_state[key]]))


class Actor(nn.Module):
    def __init__(self, obs_dim, action_space, hypothesis_dim=0, hidden_dim=256, stand_in=None):  # ALH: d_H
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + hypothesis_dim, hidden_dim)  # ALH: [s, h]
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc_mu = nn.Linear(hidden_dim, action_space.shape[0])
        # action rescaling
        self.register_buffer("action_scale", torch.tensor((action_space.high - action_space.low) / 2.0,
                                                          dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor((action_space.high + action_space.low) / 2.0,
                                                         dtype=torch.float32))
        self.register_buffer("stand_in", stand_in)  # --stand-in-hypothesis: the h read when none is given

    def forward(self, x, h=None):  # ALH: h
        h = with_stand_in(h, self.stand_in, x)  # ALH
        x = x if h is None else torch.cat([x, h], 1)  # ALH
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        x = torch.tanh(self.fc_mu(x))
        return x * self.action_scale + self.action_bias


def evaluate(actor, model, args, device, eval_seed, capture_states=False, scaling=None,  # ALH: model
             hypothesis_input=None):  # ALH
    """(returns, episodes, last h') of deterministic episodes whose h' starts at the live h_0 in every episode (in the
    first only with --authors-rollout) and adapts unless --no-adaptation."""
    env = make_env(args.env_id, eval_seed, 0, False, "", model, adaptive=args.adaptation,  # ALH: model, adaptation
                   reset_hypothesis=not args.authors_rollout, scaling=scaling, hypothesis_input=hypothesis_input)()
    return evaluate_actor(env, actor, device, args.eval_episodes, eval_seed, bias_scheme_eval_options(args.bias_scheme),
                          capture_states, scaling)


def twin_q_min(qf1, qf2, h, device, scaling=None):  # ALH: h
    """min(Q1, Q2)(s, a, h) of numpy raw states and actions: what value curves read."""
    return value_reader(lambda s, a, hs: torch.min(qf1(s, a, hs), qf2(s, a, hs)), h, device, scaling)  # ALH


def folded(actor, qf, obs_dim, action_space, hidden_dim):
    """--stand-in-hypothesis start-only, bias-step: plain-width copies of a constant-h actor and critics that compute
    the same functions, each first layer's W_h h folded into its bias and W_h dropped."""
    constant, columns = actor.stand_in, slice(obs_dim, obs_dim + actor.stand_in.shape[1])
    with torch.random.fork_rng(devices=[]):  # drawing the copies' weights would shift the constant-h agent's stream
        plain_actor = Actor(obs_dim, action_space, 0, hidden_dim)
        plain_qf = TwinQNetwork(obs_dim, action_space.shape[0], 0, hidden_dim)
    actor_fc1 = fold_into_bias(actor.fc1.weight.detach(), actor.fc1.bias.detach(), columns, constant)
    qf_fc1 = fold_into_bias(qf.fc1_weight.detach(), qf.fc1_bias.detach(), columns, constant)
    actor_state = {k: v for k, v in actor.state_dict().items() if k != "stand_in"}
    plain_actor.load_state_dict({**actor_state, "fc1.weight": actor_fc1[0], "fc1.bias": actor_fc1[1]})
    qf_state = {k: v for k, v in qf.state_dict().items() if k != "stand_in"}
    plain_qf.load_state_dict({**qf_state, "fc1_weight": qf_fc1[0], "fc1_bias": qf_fc1[1]})
    return plain_actor, plain_qf


def build_agent(args, obs_dim, action_space, device):
    stand_in = stand_in_hypothesis(args.stand_in_hypothesis, args.hypothesis_dim, args.seed)  # ALH: a control's h
    h_dim = args.hypothesis_dim if args.hypothesis or stand_in is not None else 0  # ALH
    actor = Actor(obs_dim, action_space, h_dim, args.hidden_dim, stand_in)  # ALH: h's width
    qf = TwinQNetwork(obs_dim, action_space.shape[0], h_dim, args.hidden_dim, stand_in)  # ALH: h's width
    if args.stand_in_hypothesis in FOLDED:  # ALH: the start-only controls, drawn as the constant-h agent
        actor, qf = folded(actor, qf, obs_dim, action_space, args.hidden_dim)  # ALH
    return actor.to(device), qf.to(device)


def adam_groups(params, first_bias, args):
    """Adam's parameter groups: all at --learning-rate, but with --stand-in-hypothesis bias-step the first layer's
    bias at k = 1 + sum |h_i| times it, the rate at which W_h h + b moves in the constant-h agent."""
    if args.stand_in_hypothesis != "bias-step":
        return [{"params": params}]
    k = bias_step_factor(stand_in_hypothesis("constant", args.hypothesis_dim, args.seed))  # ALH: its constant h
    rest = [p for p in params if p is not first_bias]
    return [{"params": rest}, {"params": [first_bias], "lr": k * args.learning_rate}]


def main(args: Args):
    check_args(args)
    env_kwargs = bias_scheme_kwargs(args.bias_scheme)
    obs_space, action_space = check_env_spaces(args.env_id, env_kwargs, "TD3")
    run = Run(args, "td3_alh", name=f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}")
    outputs = EvalOutputs(run.dir, args.save_eval_states, args.save_value_curves, run.checkpoint)
    obs_dim, scaling = obs_space.shape[0], obs_map(obs_space, args.scale_bounded_obs, args.normalize_obs)
    hyp_input = hypothesis_input(obs_space, args.scale_bounded_obs, args.hypothesis_input_scale, scaling)  # ALH

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    device = training_device(args.cuda)
    fused = True  # fused Adam: measured +16% on a plain TD3 update on CPU

    # ALH: the hypothesis model (encoder M, denoiser phi, global hypothesis h_0) with its two optimisers
    model = HypothesisModel(obs_dim, action_space.shape[0], hypothesis_dim=args.hypothesis_dim,  # ALH
                            hidden_dim=args.hypothesis_hidden_dim, learning_rate=args.hypothesis_learning_rate,
                            h0_learning_rate=args.h0_learning_rate, sigma=args.sigma,
                            noise_scale=args.hypothesis_noise_scale, distance=args.hypothesis_distance,
                            fused=fused).to(device) if args.hypothesis else None

    # env setup: SAME_STEP autoreset, so that every step is one real transition and the episode's last obs is final_obs
    envs = gym.vector.SyncVectorEnv(
        [make_env(args.env_id, args.seed, 0, args.capture_video, run.dir, model, args.adaptive, env_kwargs,  # ALH
                  scaling=scaling, hypothesis_input=hyp_input)],  # ALH
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    action_low, action_high = envs.single_action_space.low, envs.single_action_space.high
    # per-dimension bounds (CleanRL clamps with the first dimension's only)
    action_low_t, action_high_t = torch.tensor(np.array([action_low, action_high]), dtype=torch.float32, device=device)

    actor, qf = build_agent(args, obs_dim, action_space, device)  # qf: the twin critics Q1 and Q2
    # Each target is drawn as part of a whole agent, then overwritten: the published runs' random stream, which
    # building the two targets alone would shift (and every number after it).
    qf_target = build_agent(args, obs_dim, action_space, device)[1]
    target_actor = build_agent(args, obs_dim, action_space, device)[0]
    target_actor.load_state_dict(actor.state_dict())
    qf_target.load_state_dict(qf.state_dict())
    # ALH: the --no-detach ablation: the actor's and the critics' losses also train M's encoder
    encoder = list(model.encoder.parameters()) if model is not None and not args.detach else []  # ALH
    q_params = adam_groups(list(qf.parameters()) + encoder, qf.fc1_bias, args)  # ALH: encoder
    q_optimizer = torch.optim.Adam(q_params, lr=args.learning_rate, fused=fused)
    actor_params = adam_groups(list(actor.parameters()) + encoder, actor.fc1.bias, args)  # ALH: encoder
    actor_optimizer = torch.optim.Adam(actor_params, lr=args.learning_rate, fused=fused)
    online = list(qf.parameters()) + list(actor.parameters())
    targets = list(qf_target.parameters()) + list(target_actor.parameters())

    rb = ReplayBuffer(args.buffer_size, obs_dim, action_space.shape[0], device)
    b_mini = mini_batch_size(args.batch_size, args.mini_batch_size)  # ALH

    if (saved := run.checkpoint) is not None:
        for net, key in [(actor, "actor"), (target_actor, "target_actor"), (actor_optimizer, "actor_optimizer"),
                         (q_optimizer, "q_optimizer")]:
            net.load_state_dict(saved[key])
        qf.load_critic_state_dicts(saved["qf1"], saved["qf2"])
        qf_target.load_critic_state_dicts(saved["qf1_target"], saved["qf2_target"])
        envs, obs = resume_training(saved, envs, rb, model, device, scaling, hyp_input)  # ALH: model, hyp_input
    else:
        # TRY NOT TO MODIFY: start the game
        obs, _ = envs.reset(seed=args.seed)

    def networks():
        """What the model file holds: every network (the critics in QNetwork's layout) and the last evaluation's h'."""
        (qf1, qf2), (qf1_target, qf2_target) = qf.critic_state_dicts(), qf_target.critic_state_dicts()
        state = {"actor": actor.state_dict(), "qf1": qf1, "qf2": qf2, "target_actor": target_actor.state_dict(),
                 "qf1_target": qf1_target, "qf2_target": qf2_target, "last_eval_h": outputs.last_h}  # ALH: last h'
        if model is not None:  # ALH
            state["hypothesis_model"] = model.state_dict()  # ALH
        if args.normalize_obs:
            state["obs_normalization"] = scaling.state_dict()
        return state

    losses, hyp_losses = {}, {}  # ALH: hyp_losses
    for global_step in run.steps():
        if args.normalize_obs and global_step == args.learning_starts:  # fixed from here on: the warm-up's statistics
            obs = fit_obs_normalization(scaling, rb, obs, run.dir, run.say)
        s_obs, h_obs = split_observation(obs, obs_dim)  # ALH: [s, h'] (h' empty without hypotheses)
        # ALGO LOGIC: put action logic here
        if global_step < args.learning_starts:
            if args.bias_scheme:
                actions = np.zeros((envs.num_envs, *envs.single_action_space.shape), dtype=np.float32)
            else:
                actions = np.array([envs.single_action_space.sample() for _ in range(envs.num_envs)])
        else:
            with torch.no_grad():
                h = None  # ALH
                if model is not None:  # ALH: ALH-a acts on the adaptive h' of the observation; ALH-g on the live
                    # h_0, or with --authors-rollout on the stale h' that the last evaluation left.
                    if args.adaptive:  # ALH
                        h = torch.as_tensor(h_obs, dtype=torch.float32, device=device)  # ALH
                    elif args.authors_rollout and outputs.last_h is not None:  # ALH
                        h = outputs.last_h.to(device).expand(len(obs), -1)  # ALH
                    else:  # ALH
                        h = model.h0.detach().expand(len(obs), -1)  # ALH
                actions = actor(torch.as_tensor(s_obs, dtype=torch.float32, device=device), h)  # ALH: h
                if not args.bias_scheme:
                    actions += torch.normal(0, actor.action_scale * args.exploration_noise)
                actions = actions.cpu().numpy().clip(action_low, action_high)

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        run.log_episodes(infos, global_step)

        # TRY NOT TO MODIFY: save data to replay buffer; the true final observation on episode end
        real_next_obs = next_obs.copy()
        for i in np.flatnonzero(infos.get("_final_obs", [])):
            real_next_obs[i] = infos["final_obs"][i]
        dones = terminations | truncations if args.truncation_as_terminal else terminations
        rb.add(obs=s_obs, next_obs=split_observation(real_next_obs, obs_dim)[0], actions=actions,  # ALH: s of [s, h']
               rewards=rewards, dones=dones)
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step >= args.learning_starts:
            data = rb.sample(args.batch_size)
            s, a, r = data["obs"], data["actions"], data["rewards"]
            h = None  # ALH
            if model is not None:  # ALH: the weak-model step, then one localized h per sample
                s_m = s if hyp_input is None else hyp_input(s)  # ALH: the states M reads (--hypothesis-input-scale)
                if global_step % args.delta_mem == 0:  # ALH
                    hyp_losses = model.weak_model_update(s_m, a, r)  # ALH
                indices = model.localization_indices(args.batch_size, b_mini)  # ALH
                h = model.localized(s_m, a, r, b_mini, indices, detach=args.detach,  # ALH
                                    localization=args.localization)  # ALH
            with torch.no_grad():
                h_next = None if h is None else h.detach()  # ALH: the same h'_i serves s_i and s'_i
                clipped_noise = (torch.randn_like(a) * args.policy_noise).clamp(
                    -args.noise_clip, args.noise_clip) * target_actor.action_scale
                next_state_actions = (target_actor(data["next_obs"], h_next) + clipped_noise).clamp(  # ALH: h
                    action_low_t, action_high_t)
                # min(Q1', Q2')(s', a', h): both target critics at once, then the smaller value
                min_qf_next_target = qf_target(data["next_obs"], next_state_actions, h_next).amin(0)  # ALH: h
                next_q_value = r + (1 - data["dones"]) * args.gamma * min_qf_next_target

            qf_a_values = qf(s, a, h)  # ALH: h; (2, B, 1): Q1(s, a, h) and Q2(s, a, h)
            next_q_values = next_q_value.expand_as(qf_a_values)
            # qf1_loss + qf2_loss, as one kernel: the mean over both critics' squared errors, twice
            qf_loss = 2 * F.mse_loss(qf_a_values, next_q_values)

            # optimize the model
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()

            if global_step % args.policy_frequency == 0:
                if model is not None and not args.detach:  # ALH: the critic step changed M in place:
                    # rebuild h' (same multisets) for the actor
                    h = model.localized(s_m, a, r, b_mini, indices, detach=False, localization=args.localization)  # ALH
                # the actor step needs no gradient for the critics' weights: skip computing it
                qf.requires_grad_(False)
                actor_loss = -qf.q1(s, actor(s, h), h).mean()  # ALH: h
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
                qf1_loss, qf2_loss = F.mse_loss(qf_a_values.detach(), next_q_values, reduction="none").mean(dim=(1, 2))
                losses.update(qf1_loss=qf1_loss, qf2_loss=qf2_loss)
                check_finite({**losses, **hyp_losses}, global_step, run.dir)  # ALH: hyp_losses
                run.writer.add_scalar("losses/qf1_values", qf_a_values[0].mean().item(), global_step)
                run.log_losses(losses, global_step)
                run.log_losses(hyp_losses, global_step, "hypothesis")  # ALH

        if run.evaluation_due(global_step):
            step = global_step + 1
            returns, episodes, last_h = evaluate(actor, model, args, device, args.seed + 100_000 + step,  # ALH: model
                                                 args.save_eval_states, scaling, hyp_input)  # ALH: hyp_input
            run.record_evaluation(step, returns)
            outputs.record(step, episodes, last_h, lambda h: twin_q_min(qf.q1, qf.q2, h, device, scaling))  # ALH: h'

        if run.checkpoint_due(global_step):
            state = {**networks(), **outputs.state_dict(), **hypothesis_checkpoint(model), "obs": obs,  # ALH: model
                     "q_optimizer": q_optimizer.state_dict(), "actor_optimizer": actor_optimizer.state_dict(),
                     "replay_buffer": rb.state_dict(), "envs": snapshot_envs(envs)}
            run.save_checkpoint(global_step + 1, state, device, losses={**losses, **hyp_losses})  # ALH: hyp_losses

    run.finish(networks())
    envs.close()
    return run.eval_rows


def evaluate_model(args: Args):
    """--evaluate-model: the model file's actor, rebuilt from the file's own flags, over --eval-episodes."""
    check_model_evaluation(args)
    check_args(args)
    file = ModelFile(args, Args, "td3_alh", "TD3")
    actor = build_agent(file.args, file.obs_dim, file.action_space, file.device)[0]
    file.load(actor)
    return file.report(evaluate(actor, file.model, file.args, file.device, args.seed + 200_000, scaling=file.scaling,
                                hypothesis_input=file.hypothesis_input)[0])  # ALH: M and the states it reads


if __name__ == "__main__":
    with one_sentence_errors("td3_alh"):
        args = parse_command_line(Args, "td3_alh")  # --resume PATH alone: the checkpoint's flags
        (evaluate_model if args.evaluate_model else main)(args)
