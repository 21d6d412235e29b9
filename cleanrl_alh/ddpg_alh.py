# DDPG augmented with hypotheses (ALH, "Augmenting Decision with Hypothesis in RL", ICML 2024),
# in the style of CleanRL's ddpg_continuous_action.py. ALH-g: --hypothesis (default);
# ALH-a: --adaptive; plain DDPG from the same code: --no-hypothesis.
# Everything about hypotheses lives in alh_wrappers; everything about the agent lives here.
import math
import os
import random
import sys
import time
from dataclasses import asdict, dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from tqdm import tqdm

from alh_wrappers import HypothesisModel, HypothesisObservationWrapper
from cleanrl_alh.run_files import (
    NUMPY_SEED,
    ConfigError,
    check_alh_only,
    check_budget,
    check_finite,
    check_ranges,
    check_same_flags,
    env_spec,
    flag,
    hypothesis_input,
    is_multinorm,
    load_checkpoint,
    load_weights,
    multinorm_value_curve,
    non_negative,
    obs_scaling,
    open_writer,
    parse_command_line,
    positive,
    restore_envs,
    rng_state,
    save_atomically,
    saved_args,
    set_rng_state,
    snapshot_envs,
    write_eval_csv,
    write_eval_states,
    write_value_curves,
)


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """make cuDNN pick deterministic kernels (`torch.backends.cudnn.deterministic`); --no-torch-deterministic lets
    it pick faster ones that may differ from run to run on a GPU (the CPU is deterministic either way)"""
    cuda: bool = True
    """train on the GPU when one is available; --no-cuda: on the CPU"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases"""
    wandb_project_name: str = "cleanRL"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """whether to capture videos of the agent performances (check out `runs/{run_name}/videos`)"""
    save_model: bool = False
    """whether to save the model (actor, critic, targets, hypothesis model) into `runs/{run_name}`"""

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
    """treat time-limit truncation as terminal (the authors' setting); default: bootstrap through it"""
    hidden_dim: int = 256
    """width of the two hidden layers of the actor and the critic (the authors' case study: 64)"""
    scale_bounded_obs: bool = False
    """map each observation dimension whose Box has both bounds finite onto [-1, 1] before anything sees it
    (replay buffer, actor, critic and, unless --hypothesis-input-scale says otherwise, the hypothesis
    model); dimensions without them, all of MuJoCo's, pass unchanged. Saved evaluation states and value curves
    stay in raw states. Off: the raw states of the authors (on MultiNormEnv, s in [0, 600])"""
    hypothesis_input_scale: Literal["same", "raw", "scaled"] = "same"
    """the states the hypothesis model reads (its weak-model updates, localized hypotheses and the adaptive h'):
    'same' as the actor and critic (--scale-bounded-obs or not), or 'raw' or 'scaled' whatever they get
    (dimensions without both bounds finite, all of MuJoCo's, are the same either way)"""

    # ALH specific arguments
    hypothesis: bool = True
    """augment actor and critic with hypotheses (ALH); --no-hypothesis is plain DDPG"""
    adaptive: bool = False
    """collect training data with the adaptive h' (ALH-a); default: with the live h_0 (ALH-g)"""
    detach: bool = True
    """hypotheses fed to actor and critic carry no gradient; --no-detach is the ablation"""
    localization: bool = True
    """one localized hypothesis per batch sample; --no-localization: one M(o) per batch (ablation)"""
    adaptation: bool = True
    """evaluation adapts h' after every step; --no-adaptation keeps h_0 fixed (ablation)"""
    authors_rollout: bool = False
    """reproduce the authors' two rollout quirks: ALH-g collects training data with the h' left at the end
    of the last evaluation, and evaluation resets h' once per evaluation instead of at every episode"""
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
    bias_scheme: bool = False
    """MultiNormEnv bias scheme: training episodes start in U(200, 260), warm-up actions are zero, no
    exploration noise; evaluation still starts from U(0, 600)"""

    # Evaluation, outputs and checkpoints
    eval_frequency: int = 5000
    """evaluate the policy every this many steps"""
    eval_episodes: int = 10
    """number of episodes of each evaluation"""
    save_eval_states: bool = False
    """store the states visited by evaluation episodes in `runs/{run_name}/eval_states.npz`"""
    save_value_curves: bool = False
    """MultiNormEnv only: at every evaluation, store the critic's value curve over s' in [0, 600] (the paper's
    value monitoring; an ALH critic gets the h' that evaluation left) in `runs/{run_name}/value_curves.npz`"""
    log_frequency: int = 100
    """write losses to TensorBoard every this many steps (the only host synchronisations)"""
    checkpoint_frequency: int = 0
    """write a checkpoint to resume from every this many steps (0: never)"""
    resume: str | None = None
    """continue training from this checkpoint, in the folder that holds it and with the checkpoint's flags; a flag
    given beside it may change run control and outputs (--total-timesteps, --eval-episodes, --save-model, ...),
    and an algorithm flag that differs from the checkpoint's is refused"""
    evaluate_checkpoint: str | None = None
    """only evaluate this saved model (--save-model) for --eval-episodes episodes, then exit"""
    runs_dir: str = "runs"
    """folder of the run folders"""
    torch_threads: int = 0
    """number of torch CPU threads (0: torch's default)"""
    progress: bool = True
    """show a progress bar with steps, SPS and the latest evaluation return"""


# Flags that may differ between a checkpoint and the run that resumes it: run control, and outputs that change
# no number of the run (evaluation draws no random numbers; value curves only read the critics).
RUN_CONTROL_FIELDS = {"total_timesteps", "resume", "checkpoint_frequency", "track", "wandb_project_name",
                      "wandb_entity", "progress", "evaluate_checkpoint", "torch_threads", "cuda", "runs_dir",
                      "exp_name", "save_model", "save_eval_states", "save_value_curves", "eval_episodes",
                      "log_frequency"}
# ALH-only switches, refused beside --no-hypothesis (the sizes and rates of the hypothesis model are not: a grid may
# pass one set of them to every agent, and a plain agent builds no model to use them)
ALH_SWITCHES = ["adaptive", "detach", "localization", "adaptation", "authors_rollout", "hypothesis_input_scale"]


# Every numeric flag and what it must be, checked before anything is built (a test walks them all).
NUMERIC_RULES = {
    "seed": NUMPY_SEED,
    "total_timesteps": (positive, "positive"),
    "learning_rate": (positive, "positive"),
    "buffer_size": (positive, "positive"),
    "gamma": (lambda x: 0 <= x <= 1, "in [0, 1]"),
    "tau": (lambda x: 0 < x <= 1, "in (0, 1]"),
    "batch_size": (positive, "positive"),
    "exploration_noise": (non_negative, "non-negative"),
    "learning_starts": (non_negative, "non-negative"),
    "policy_frequency": (positive, "positive"),
    "hidden_dim": (positive, "positive"),
    "hypothesis_dim": (positive, "positive"),
    "hypothesis_hidden_dim": (positive, "positive"),
    "hypothesis_learning_rate": (positive, "positive"),
    "h0_learning_rate": (positive, "positive"),
    "delta_mem": (positive, "positive"),
    "mini_batch_size": (positive, "positive"),
    "sigma": (lambda x: math.isfinite(x) and x >= 0, "a finite non-negative number"),
    "hypothesis_noise_scale": (lambda x: math.isfinite(x) and x >= 0, "a finite non-negative number"),
    "eval_frequency": (positive, "positive"),
    "eval_episodes": (positive, "positive"),
    "log_frequency": (positive, "positive"),
    "checkpoint_frequency": (non_negative, "non-negative (0: no checkpoints)"),
    "torch_threads": (non_negative, "non-negative (0: torch's default)"),
}


def check_args(args: Args) -> None:
    check_ranges(args, NUMERIC_RULES)
    check_alh_only(args, ALH_SWITCHES)
    check_budget(args)
    if args.learning_starts < args.batch_size:
        raise ConfigError(f"--learning-starts ({args.learning_starts}) must be at least --batch-size "
                          f"({args.batch_size}): the first update samples a full batch.")
    if args.buffer_size < args.batch_size:
        raise ConfigError(f"--buffer-size ({args.buffer_size}) must be at least --batch-size ({args.batch_size}).")
    if args.hypothesis:
        b_mini = mini_batch_size(args)
        if not 1 <= b_mini <= args.batch_size:
            raise ConfigError(f"--mini-batch-size must be in [1, --batch-size = {args.batch_size}], got {b_mini}.")
        if args.batch_size < 3:
            raise ConfigError("--batch-size must be at least 3 with hypotheses (the weak model splits the batch).")
    env_spec(args.env_id)  # an unknown id, or a module:id whose module does not import: one sentence
    for name in ("bias_scheme", "save_value_curves"):
        if getattr(args, name) and not is_multinorm(args.env_id):
            raise ConfigError(f"{flag(name)} only applies to MultiNormEnv-v0, not {args.env_id!r}.")
    if args.capture_video:
        try:
            import moviepy  # noqa: F401
        except ImportError:
            raise ConfigError("--capture-video needs moviepy: pip install 'cleanrl-alh[video]'.") from None


def mini_batch_size(args: Args) -> int:
    return args.batch_size // 2 if args.mini_batch_size is None else args.mini_batch_size


def make_env(env_id, seed, idx, capture_video, run_dir, model=None, adaptive=False, env_kwargs=None,
             reset_hypothesis=True, scaling=None, hypothesis_input=None):
    def thunk():
        kwargs = dict(env_kwargs or {})
        if capture_video and idx == 0:
            kwargs["render_mode"] = "rgb_array"
        env = gym.make(env_id, **kwargs)
        if scaling is not None:  # --scale-bounded-obs: buffer, networks and hypothesis model all see scaled states
            env = scaling.wrap(env)
        if capture_video and idx == 0:
            env = gym.wrappers.RecordVideo(env, os.path.join(run_dir, "videos"))
        env = gym.wrappers.RecordEpisodeStatistics(env)
        if model is not None:
            env = HypothesisObservationWrapper(env, model, adaptive=adaptive, reset_hypothesis=reset_hypothesis,
                                               hypothesis_input=hypothesis_input)
        env.action_space.seed(seed)
        return env

    return thunk


# ALGO LOGIC: initialize agent here:
class QNetwork(nn.Module):
    def __init__(self, obs_dim, action_dim, hypothesis_dim=0, hidden_dim=256):
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + hypothesis_dim + action_dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc3 = nn.Linear(hidden_dim, 1)

    def forward(self, x, a, h=None):
        x = torch.cat([x, a] if h is None else [x, h, a], 1)
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return self.fc3(x)


class Actor(nn.Module):
    def __init__(self, obs_dim, action_space, hypothesis_dim=0, hidden_dim=256):
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + hypothesis_dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, hidden_dim)
        self.fc_mu = nn.Linear(hidden_dim, action_space.shape[0])
        # action rescaling
        self.register_buffer("action_scale", torch.tensor((action_space.high - action_space.low) / 2.0,
                                                          dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor((action_space.high + action_space.low) / 2.0,
                                                         dtype=torch.float32))

    def forward(self, x, h=None):
        x = x if h is None else torch.cat([x, h], 1)
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        x = torch.tanh(self.fc_mu(x))
        return x * self.action_scale + self.action_bias


class ReplayBuffer:
    """Preallocated on the training device: adding and sampling never allocate on the host. It stores the
    env's states without h' (scaled with --scale-bounded-obs); the hypotheses for training come from
    localization. A row holds a whole transition, its fields side by side, so that adding is one write and
    sampling one gather (the fields are views of it)."""

    def __init__(self, capacity, obs_dim, action_dim, device):
        self.capacity, self.pos, self.size = capacity, 0, 0
        self.fields = {"obs": obs_dim, "actions": action_dim, "rewards": 1, "next_obs": obs_dim, "dones": 1}
        self.columns, width = {}, 0
        for name, dim in self.fields.items():
            self.columns[name], width = slice(width, width + dim), width + dim
        self.rows = torch.zeros((capacity, width), dtype=torch.float32, device=device)

    def add(self, **rows):
        n = len(rows["obs"])
        idx = (self.pos + np.arange(n)) % self.capacity
        row = np.concatenate([np.asarray(rows[name], np.float32).reshape(n, -1) for name in self.fields], axis=1)
        self.rows[idx] = torch.as_tensor(row, device=self.rows.device)
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size):
        idx = torch.randint(self.size, (batch_size,), device=self.rows.device)
        batch = self.rows[idx]
        return {name: batch[:, columns] for name, columns in self.columns.items()}

    def state_dict(self):
        return {"pos": self.pos, "size": self.size,
                # clone: a field's columns come out contiguous, without the rest of the preallocated rows
                "data": {name: self.rows[: self.size, self.columns[name]].cpu().clone() for name in self.fields}}

    def load_state_dict(self, state):
        self.pos, self.size = state["pos"], state["size"]
        for name, tensor in state["data"].items():
            self.rows[: self.size, self.columns[name]] = tensor.to(self.rows.device)


def evaluate(actor, model, args, device, eval_seed, capture_states=False, scaling=None, hypothesis_input=None):
    """Deterministic episodes from a fresh env; h' starts at the live h_0 in every episode (in the first
    one only with --authors-rollout) and adapts after each step unless --no-adaptation.
    Returns (returns, episodes, last h'): with ``capture_states``, each episode's raw states, executed actions
    and (ALH) the norm of the h' each action was chosen with, else None per episode; ``scaling``: the run's
    --scale-bounded-obs map, or None; ``hypothesis_input``: the map to M's states (--hypothesis-input-scale),
    or None."""
    env = make_env(args.env_id, eval_seed, 0, False, "", model, adaptive=args.adaptation,
                   reset_hypothesis=not args.authors_rollout, scaling=scaling, hypothesis_input=hypothesis_input)()
    raw = (lambda x: x) if scaling is None else scaling.raw
    obs_dim = env.unwrapped.observation_space.shape[0]
    # Under the bias scheme only training starts in U(200, 260); evaluation starts from U(0, 600).
    options = {"init_range": (0.0, 600.0)} if args.bias_scheme else None
    returns, states, last_h = [], [], None
    actor.eval()
    for episode in range(args.eval_episodes):
        obs, _ = env.reset(seed=eval_seed + episode, options=options)
        done, episode_return = False, 0.0
        trace = {"states": [raw(obs[:obs_dim])], "actions": [], "h_norms": []}
        while not done:
            with torch.no_grad():
                o = torch.as_tensor(obs, dtype=torch.float32, device=device).unsqueeze(0)
                h = o[:, obs_dim:] if model is not None else None
                action = actor(o[:, :obs_dim], h)[0].cpu().numpy().clip(env.action_space.low, env.action_space.high)
            if capture_states:
                trace["actions"].append(action)
                if model is not None:
                    trace["h_norms"].append(np.linalg.norm(obs[obs_dim:]))
            obs, reward, terminated, truncated, _ = env.step(action)
            episode_return += float(reward)
            trace["states"].append(raw(obs[:obs_dim]))
            done = terminated or truncated
        returns.append(episode_return)
        states.append({k: np.stack(v) for k, v in trace.items() if v} if capture_states else None)
        if model is not None:
            last_h = obs[obs_dim:].copy()
    actor.train()
    env.close()
    return returns, states, last_h


def critic_values(qf, h, device, scaling=None):
    """Q(s, a, h) as a function of numpy raw states and actions, without gradients (what the value curve
    reads); ``h``: one hypothesis given to every row, or None; ``scaling``: the run's --scale-bounded-obs map,
    applied to the states first, or None."""
    def q(s, a):
        with torch.no_grad():
            s = s if scaling is None else scaling(s)
            s, a = (torch.as_tensor(x, dtype=torch.float32, device=device) for x in (s, a))
            hs = None if h is None else h.to(device).reshape(1, -1).expand(len(s), -1)
            return qf(s, a, hs).cpu().numpy()
    return q


def build_agent(args, envs, device):
    obs_dim = envs.single_observation_space.shape[0]
    action_space = envs.single_action_space
    if args.hypothesis:
        obs_dim -= args.hypothesis_dim
    h_dim = args.hypothesis_dim if args.hypothesis else 0
    actor = Actor(obs_dim, action_space, h_dim, args.hidden_dim).to(device)
    qf1 = QNetwork(obs_dim, action_space.shape[0], h_dim, args.hidden_dim).to(device)
    return actor, qf1


def check_env_spaces(env_id, env_kwargs):
    env_spec(env_id)  # registers what gym.make needs (MultiNormEnv-v0, a module:id's module)
    try:
        probe = gym.make(env_id, **env_kwargs)
    except Exception as e:
        raise ConfigError(f"cannot make environment {env_id!r}: {e}") from None
    obs_space, act_space = probe.observation_space, probe.action_space
    probe.close()
    if not isinstance(act_space, gym.spaces.Box):
        raise ConfigError(f"{env_id} has a {type(act_space).__name__} action space; DDPG needs a continuous "
                          "(Box) action space.")
    if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1):
        raise ConfigError(f"{env_id} has observation space {obs_space}; this script needs a flat Box.")
    return obs_space, act_space


def main(args: Args):
    check_args(args)
    resume = None
    if args.resume:
        resume = load_checkpoint(args.resume, "ddpg_alh", required=("args", "actor", "step", "envs"), trusted=True)
    if resume is not None:
        check_same_flags(args, resume["args"], RUN_CONTROL_FIELDS)
        check_budget(args, resume["step"])
        # the run goes on in the folder that holds its checkpoint, wherever that folder was moved
        run_name, run_dir = resume["run_name"], os.path.dirname(os.path.abspath(args.resume))
    else:
        run_name = f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
        run_dir = os.path.join(args.runs_dir, run_name)
    env_kwargs = {"init_range": (200.0, 260.0)} if args.bias_scheme else {}
    obs_space, action_space = check_env_spaces(args.env_id, env_kwargs)
    obs_dim, scaling = obs_space.shape[0], obs_scaling(obs_space, args.scale_bounded_obs)
    hyp_input = hypothesis_input(obs_space, args.scale_bounded_obs, args.hypothesis_input_scale)

    if args.track:
        try:
            import wandb
        except ImportError:
            raise ConfigError("--track needs wandb: pip install 'cleanrl-alh[tracking]'.") from None
        wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                   config=vars(args), name=run_name, monitor_gym=True, save_code=True)
    writer = open_writer(run_dir, args, resumed_step=None if resume is None else resume["step"])

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    fused = True  # fused Adam: measured +16% on a plain TD3 update on CPU

    model = None
    if args.hypothesis:
        model = HypothesisModel(obs_dim, action_space.shape[0],
                                hypothesis_dim=args.hypothesis_dim, hidden_dim=args.hypothesis_hidden_dim,
                                learning_rate=args.hypothesis_learning_rate, h0_learning_rate=args.h0_learning_rate,
                                sigma=args.sigma, noise_scale=args.hypothesis_noise_scale,
                                distance=args.hypothesis_distance, fused=fused).to(device)

    # env setup: SAME_STEP autoreset, so that every step is one real transition and the true final
    # observation of an episode arrives in infos["final_obs"].
    envs = gym.vector.SyncVectorEnv(
        [make_env(args.env_id, args.seed, 0, args.capture_video, run_dir, model, args.adaptive, env_kwargs,
                  scaling=scaling, hypothesis_input=hyp_input)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    action_low, action_high = envs.single_action_space.low, envs.single_action_space.high

    actor, qf1 = build_agent(args, envs, device)
    target_actor, qf1_target = build_agent(args, envs, device)
    target_actor.load_state_dict(actor.state_dict())
    qf1_target.load_state_dict(qf1.state_dict())
    critic_params = list(qf1.parameters())
    actor_params = list(actor.parameters())
    if model is not None and not args.detach:
        # no-detach ablation: actor and critic losses also train the encoder M.
        critic_params += list(model.encoder.parameters())
        actor_params += list(model.encoder.parameters())
    q_optimizer = torch.optim.Adam(critic_params, lr=args.learning_rate, fused=fused)
    actor_optimizer = torch.optim.Adam(actor_params, lr=args.learning_rate, fused=fused)
    online = list(qf1.parameters()) + list(actor.parameters())
    targets = list(qf1_target.parameters()) + list(target_actor.parameters())

    rb = ReplayBuffer(args.buffer_size, obs_dim, envs.single_action_space.shape[0], device)
    b_mini = mini_batch_size(args)
    eval_rows, eval_states, value_curves, last_eval_h = [], {}, {}, None
    start_step = 0

    if resume is not None:
        for net, key in [(actor, "actor"), (qf1, "qf1"), (target_actor, "target_actor"), (qf1_target, "qf1_target"),
                         (q_optimizer, "q_optimizer"), (actor_optimizer, "actor_optimizer")]:
            net.load_state_dict(resume[key])
        if model is not None:
            model.load_state_dict(resume["hypothesis_model"])
        rb.load_state_dict(resume["replay_buffer"])
        envs.close()
        envs = restore_envs(resume["envs"], model)
        obs = resume["obs"]
        eval_rows, eval_states, last_eval_h = resume["eval_rows"], resume["eval_states"], resume["last_eval_h"]
        value_curves = resume.get("value_curves", {})
        start_step = resume["step"]
        set_rng_state(resume["rng"], device)
    else:
        # TRY NOT TO MODIFY: start the game
        obs, _ = envs.reset(seed=args.seed)

    def agent_state():
        state = {"script": "ddpg_alh", "args": asdict(args), "run_name": run_name,
                 "actor": actor.state_dict(), "qf1": qf1.state_dict(),
                 "target_actor": target_actor.state_dict(), "qf1_target": qf1_target.state_dict(),
                 "last_eval_h": last_eval_h}
        if model is not None:
            state["hypothesis_model"] = model.state_dict()
        return state

    progress = tqdm(total=args.total_timesteps, initial=start_step, disable=not args.progress,
                    dynamic_ncols=True, file=sys.stdout)
    losses, hyp_losses = {}, {}
    start_time, sps_start_step = time.time(), start_step
    for global_step in range(start_step, args.total_timesteps):
        # ALGO LOGIC: put action logic here
        if global_step < args.learning_starts:
            if args.bias_scheme:
                actions = np.zeros((envs.num_envs, *envs.single_action_space.shape), dtype=np.float32)
            else:
                actions = np.array([envs.single_action_space.sample() for _ in range(envs.num_envs)])
        else:
            with torch.no_grad():
                o = torch.as_tensor(obs, dtype=torch.float32, device=device)
                h = None
                if model is not None:
                    # ALH-a acts on the adaptive h' of the observation; ALH-g on the live h_0, or with
                    # --authors-rollout on the stale h' that the last evaluation left.
                    if args.adaptive:
                        h = o[:, obs_dim:]
                    elif args.authors_rollout and last_eval_h is not None:
                        h = last_eval_h.to(device).expand(len(o), -1)
                    else:
                        h = model.h0.detach().expand(len(o), -1)
                actions = actor(o[:, :obs_dim], h)
                if not args.bias_scheme:
                    actions += torch.normal(0, actor.action_scale * args.exploration_noise)
                actions = actions.cpu().numpy().clip(action_low, action_high)

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        if "final_info" in infos:
            final = infos["final_info"]
            for i in np.flatnonzero(final.get("_episode", [])):
                writer.add_scalar("charts/episodic_return", final["episode"]["r"][i], global_step)
                writer.add_scalar("charts/episodic_length", final["episode"]["l"][i], global_step)

        # TRY NOT TO MODIFY: save data to replay buffer; the true final observation on episode end
        real_next_obs = next_obs.copy()
        for i in np.flatnonzero(infos.get("_final_obs", [])):
            real_next_obs[i] = infos["final_obs"][i]
        dones = terminations | truncations if args.truncation_as_terminal else terminations
        rb.add(obs=obs[:, :obs_dim], next_obs=real_next_obs[:, :obs_dim], actions=actions, rewards=rewards,
               dones=dones)
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step >= args.learning_starts:
            data = rb.sample(args.batch_size)
            s, a, r = data["obs"], data["actions"], data["rewards"]
            h = None
            if model is not None:
                s_m = s if hyp_input is None else hyp_input(s)  # the states M reads (--hypothesis-input-scale)
                if global_step % args.delta_mem == 0:
                    hyp_losses = model.weak_model_update(s_m, a, r)
                indices = model.localization_indices(args.batch_size, b_mini)
                h = model.localized(s_m, a, r, b_mini, indices, detach=args.detach, localization=args.localization)
            with torch.no_grad():
                h_next = None if h is None else h.detach()  # the same h'_i serves s_i and s'_i
                # DDPG: the target action is the target actor's, with no target policy smoothing noise
                next_state_actions = target_actor(data["next_obs"], h_next)
                qf1_next_target = qf1_target(data["next_obs"], next_state_actions, h_next)
                next_q_value = r + (1 - data["dones"]) * args.gamma * qf1_next_target

            qf1_a_values = qf1(s, a, h)
            qf1_loss = F.mse_loss(qf1_a_values, next_q_value)

            # optimize the model
            q_optimizer.zero_grad()
            qf1_loss.backward()
            q_optimizer.step()

            if global_step % args.policy_frequency == 0:
                if model is not None and not args.detach:
                    # the critic step changed M in place: rebuild h' (same multisets) for the actor
                    h = model.localized(s_m, a, r, b_mini, indices, detach=False, localization=args.localization)
                # the actor step needs no gradient for the critic's weights: skip computing it
                qf1.requires_grad_(False)
                actor_loss = -qf1(s, actor(s, h), h).mean()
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
                check_finite({**losses, **hyp_losses}, global_step, run_dir)
                writer.add_scalar("losses/qf1_values", qf1_a_values.mean().item(), global_step)
                for name, value in losses.items():
                    writer.add_scalar(f"losses/{name}", value.item(), global_step)
                for name, value in hyp_losses.items():
                    writer.add_scalar(f"hypothesis/{name}", value.item(), global_step)

        if (global_step + 1) % args.log_frequency == 0:
            sps = int((global_step + 1 - sps_start_step) / (time.time() - start_time))
            writer.add_scalar("charts/SPS", sps, global_step)
            progress.set_postfix(SPS=sps, eval=f"{np.mean(eval_rows[-1]['returns']):.2f}" if eval_rows else "-")
            progress.update(args.log_frequency)

        if (global_step + 1) % args.eval_frequency == 0:
            step = global_step + 1
            returns, states, last_h = evaluate(actor, model, args, device, args.seed + 100_000 + step,
                                               args.save_eval_states, scaling, hyp_input)
            if last_h is not None:  # a tensor: the saved model holds tensors only (weights_only=True loads it)
                last_eval_h = torch.as_tensor(last_h)
            eval_rows.append({"step": step, "returns": returns})
            writer.add_scalar("eval/episodic_return", np.mean(returns), global_step)
            writer.add_scalar("eval/episodic_return_std", np.std(returns), global_step)
            write_eval_csv(os.path.join(run_dir, "eval.csv"), eval_rows)
            if args.save_eval_states:
                eval_states[step] = states
                write_eval_states(os.path.join(run_dir, "eval_states.npz"), eval_states)
            if args.save_value_curves:  # reads the critic only: no random numbers, nothing else changes
                value_curves[step] = multinorm_value_curve(critic_values(qf1, last_eval_h, device, scaling))
                write_value_curves(os.path.join(run_dir, "value_curves.npz"), value_curves)
            progress.write(f"step={step} eval_return={np.mean(returns):.2f} +- {np.std(returns):.2f}")

        if args.checkpoint_frequency and (global_step + 1) % args.checkpoint_frequency == 0:
            if losses:
                check_finite({**losses, **hyp_losses}, global_step, run_dir)
            ckpt = agent_state()
            ckpt.update(step=global_step + 1, q_optimizer=q_optimizer.state_dict(),
                        actor_optimizer=actor_optimizer.state_dict(), replay_buffer=rb.state_dict(),
                        envs=snapshot_envs(envs), obs=obs,
                        eval_rows=eval_rows, eval_states=eval_states, value_curves=value_curves,
                        rng=rng_state(device))
            save_atomically(ckpt, os.path.join(run_dir, "checkpoint.pt"))
    progress.close()

    if args.save_model:
        model_path = os.path.join(run_dir, f"{args.exp_name}.cleanrl_model")
        save_atomically(agent_state(), model_path)
        print(f"model saved to {model_path}")

    envs.close()
    writer.close()
    return eval_rows


def evaluate_checkpoint(args: Args):
    """Load a saved model (tensors only, weights_only=True) and report mean and std return over --eval-episodes."""
    check_args(args)
    ckpt = load_checkpoint(args.evaluate_checkpoint, "ddpg_alh")
    saved = saved_args(Args, ckpt, eval_episodes=args.eval_episodes, adaptation=args.adaptation, seed=args.seed,
                       evaluate_checkpoint=args.evaluate_checkpoint)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    env_kwargs = {"init_range": (200.0, 260.0)} if saved.bias_scheme else {}
    obs_space, action_space = check_env_spaces(saved.env_id, env_kwargs)
    obs_dim = obs_space.shape[0]
    h_dim = saved.hypothesis_dim if saved.hypothesis else 0
    actor = Actor(obs_dim, action_space, h_dim, saved.hidden_dim).to(device)
    model = None
    if saved.hypothesis:
        model = HypothesisModel(obs_dim, action_space.shape[0], hypothesis_dim=saved.hypothesis_dim,
                                hidden_dim=saved.hypothesis_hidden_dim).to(device)
    load_weights(args.evaluate_checkpoint, "ddpg_alh", ckpt, {"actor": actor, "hypothesis_model": model})
    returns, _, _ = evaluate(actor, model, saved, device, args.seed + 200_000,
                             scaling=obs_scaling(obs_space, saved.scale_bounded_obs),
                             hypothesis_input=hypothesis_input(obs_space, saved.scale_bounded_obs,
                                                               saved.hypothesis_input_scale))
    mode = "no hypothesis" if model is None else ("adaptive h'" if saved.adaptation else "fixed h_0")
    print(f"{args.evaluate_checkpoint}: {saved.env_id}, {len(returns)} episodes, {mode}: "
          f"mean return {np.mean(returns):.2f} +- {np.std(returns):.2f}")
    return returns


if __name__ == "__main__":
    try:
        cli_args = parse_command_line(Args, "ddpg_alh")  # --resume PATH alone: the checkpoint's flags
        if cli_args.evaluate_checkpoint:
            evaluate_checkpoint(cli_args)
        else:
            main(cli_args)
    except (ConfigError, FloatingPointError) as error:
        raise SystemExit(f"ddpg_alh.py: error: {error}") from None
