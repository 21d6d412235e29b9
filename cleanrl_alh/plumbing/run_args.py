"""The flags every agent script shares and that change no update of its learner (``RunArgs``: seeding, the device,
tracking, the run's evaluations (only --authors-rollout's ALH-g acts on what the last one left), logging,
checkpoints and folder), and those the online scripts share that only the run plumbing reads (``OnlineRunArgs``: the
input maps of ``obs_maps.run_inputs`` and the evaluations' outputs of ``eval_outputs.EvalOutputs``). Each script's
``Args`` extends them with its algorithm's flags (and ``hypotheses.HypothesisArgs``, ALH's), so that tyro lists
these first, as CleanRL's scripts list their general flags first."""

from dataclasses import dataclass
from typing import Literal


@dataclass
class RunArgs:
    exp_name: str = ""
    """the name of this experiment (each script's default: its file name)"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """cuDNN's deterministic kernels; --no-torch-deterministic: faster ones on a GPU (the CPU is deterministic)"""
    cuda: bool = True
    """train on the GPU when one is available; --no-cuda: on the CPU"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases"""
    wandb_project_name: str = "cleanRL"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    eval_frequency: int = 5000
    """evaluate the policy every this many steps (offline: gradient steps)"""
    eval_episodes: int = 10
    """number of episodes of each evaluation"""
    evaluate_model: str | None = None
    """only evaluate this model file (written by --save-model) for --eval-episodes episodes, then exit"""
    log_frequency: int = 100
    """write losses to TensorBoard every this many steps (the only host synchronisations)"""
    checkpoint_frequency: int = 0
    """write a checkpoint to resume from every this many steps (0: never)"""
    resume: str | None = None
    """continue training from this checkpoint, in its folder and with the checkpoint's flags (a flag given beside
    it may change run control and outputs only)"""
    runs_dir: str = "runs"
    """folder of the run folders"""
    torch_threads: int = 0
    """number of torch CPU threads (0: torch's default)"""
    progress: bool = True
    """show a progress bar with steps, SPS and the latest evaluation return"""


@dataclass
class OnlineRunArgs(RunArgs):
    scale_bounded_obs: bool = False
    """map each dimension with finite bounds onto [-1, 1] for buffer, networks and M (docs/design.md#input-scale)"""
    normalize_obs: bool = False
    """standardise each dimension by the warm-up's mean and std, fixed when training starts (docs/usage.md)"""
    hypothesis_input_scale: Literal["same", "raw", "scaled"] = "same"
    """the states M reads: 'same' as the networks, the env's 'raw' ones, or 'scaled' onto [-1, 1]"""
    save_eval_states: bool = False
    """store the states visited by evaluation episodes in `runs/{run_name}/eval_states.npz`"""
    save_value_curves: bool = False
    """MultiNormEnv: each evaluation's value curve of the critics over s' in [0, 600], in value_curves.npz (ALH:
    at the h' the evaluation left)"""
