"""The flags every agent script shares and that change no update of its learner: seeding, the device, tracking,
and the run's logging, checkpoints and folder. Each script's ``Args`` extends ``RunArgs`` with its algorithm's and
ALH's flags, so that tyro lists these first, as CleanRL's scripts list theirs."""

from dataclasses import dataclass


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
    eval_episodes: int = 10
    """number of episodes of each evaluation"""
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
