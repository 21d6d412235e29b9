"""``Run``: one training run's folder (fresh, or the one of the checkpoint it resumes), its TensorBoard writer and
progress bar, its evaluations' eval.csv, its checkpoints and its model file.

A ``Run`` reads the run-control flags every script declares (--resume, --runs-dir, --total-timesteps,
--eval-frequency, --log-frequency, --checkpoint-frequency, --save-model, --exp-name, --progress, --track and
wandb's two), and knows nothing of what a script trains: the state it checkpoints is handed to it.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator

import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from cleanrl_alh.plumbing.checkpoints import load_checkpoint, rng_state
from cleanrl_alh.plumbing.checks import check_same_flags, check_total_steps
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.eval_csv import EVAL_CSV, write_eval_csv
from cleanrl_alh.plumbing.files import STOPPED, check_writable, save_atomically, write_json


def open_writer(run_dir: str, args, resumed_step: int | None = None) -> SummaryWriter:
    """The run's TensorBoard writer, with the hyperparameter table (``args``) on a fresh run.

    On resume, ``purge_step`` makes TensorBoard drop what the interrupted run logged after the
    checkpoint, so each step appears once in one clean curve."""
    if resumed_step is not None:
        return SummaryWriter(run_dir, purge_step=resumed_step)
    writer = SummaryWriter(run_dir)
    table = "\n".join(f"|{key}|{value}|" for key, value in vars(args).items())
    writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{table}")
    return writer


class Run:
    """One training run of an agent script: its folder and TensorBoard writer, the checkpoint it resumes (if any),
    and what it writes along the way, each file atomically.

    A fresh run lives in ``--runs-dir/name``; with --resume, the run goes on in the folder that holds the checkpoint,
    wherever that folder was moved, under its own name, after its algorithm flags were checked against the file's
    (``check_same_flags``). The folder is checked writable before anything trains. In the training loop::

        for global_step in run.steps():
            ...
            if run.evaluation_due(global_step):
                run.record_evaluation(global_step + 1, returns)
            if run.checkpoint_due(global_step):
                run.save_checkpoint(global_step + 1, {**networks(), ...}, device, losses)
        run.finish(networks())
    """

    def __init__(self, args, script: str, name: str, required: Iterable[str] = ("args", "actor", "step", "envs"),
                 monitor_gym: bool = True):
        self.args, self.script = args, script
        self.checkpoint = None
        if args.resume:
            self.checkpoint = load_checkpoint(args.resume, script, required=required, trusted=True)
            if any(isinstance(entry, dict) and "stand_in" in entry for entry in self.checkpoint.values()):
                raise ConfigError(f"{args.resume!r} was written while a stand-in h lived inside the networks (up to "
                                  "a8065e0): resume it with that revision, or start a fresh run.")
            check_same_flags(args, self.checkpoint["args"])
            check_total_steps(args.total_timesteps, self.checkpoint["step"])
            self.name, self.dir = self.checkpoint["run_name"], os.path.dirname(os.path.abspath(args.resume))
        else:
            self.name, self.dir = name, os.path.join(args.runs_dir, name)
        check_writable(self.dir)
        saved = self.checkpoint or {}
        self.start_step, self.eval_rows = saved.get("step", 0), saved.get("eval_rows", [])
        if args.track:
            try:
                import wandb
            except ImportError:
                raise ConfigError("--track needs wandb: pip install 'cleanrl-alh[tracking]'.") from None
            wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                       config=vars(args), name=self.name, monitor_gym=monitor_gym, save_code=True)
        self.writer = open_writer(self.dir, args, None if self.checkpoint is None else self.start_step)
        self.progress = None

    def steps(self) -> Iterator[int]:
        """The steps left to train, ``range(start step, --total-timesteps)``. After the loop body of every
        --log-frequency-th step: the steps per second to TensorBoard and the progress bar."""
        args = self.args
        self.progress = tqdm(total=args.total_timesteps, initial=self.start_step, disable=not args.progress,
                             dynamic_ncols=True, file=sys.stdout)
        start_time = time.time()
        try:
            for global_step in range(self.start_step, args.total_timesteps):
                yield global_step
                if (global_step + 1) % args.log_frequency == 0:
                    sps = int((global_step + 1 - self.start_step) / (time.time() - start_time))
                    self.writer.add_scalar("charts/SPS", sps, global_step)
                    latest = f"{np.mean(self.eval_rows[-1]['returns']):.2f}" if self.eval_rows else "-"
                    self.progress.set_postfix(SPS=sps, eval=latest)
                    self.progress.update(args.log_frequency)
        finally:
            self.progress.close()

    def say(self, line: str) -> None:
        """A line of output that leaves the progress bar whole."""
        (self.progress.write if self.progress is not None else print)(line)

    def log_episodes(self, infos: dict, global_step: int) -> None:
        """The return and length of every training episode that ended at this step, to TensorBoard."""
        if "final_info" in infos:
            final = infos["final_info"]
            for i in np.flatnonzero(final.get("_episode", [])):
                self.writer.add_scalar("charts/episodic_return", final["episode"]["r"][i], global_step)
                self.writer.add_scalar("charts/episodic_length", final["episode"]["l"][i], global_step)

    def log_losses(self, losses: dict[str, torch.Tensor], global_step: int,
                   hypothesis: dict[str, torch.Tensor] | None = None) -> None:
        """Each loss (a one-element tensor) as ``losses/name`` to TensorBoard, and each of the hypothesis model's
        (``hypothesis``) as ``hypothesis/name``: the only host synchronisations. A loss that is not finite stops the
        run first (``check_finite``)."""
        hypothesis = hypothesis or {}
        self.check_finite({**losses, **hypothesis}, global_step)
        for prefix, values in (("losses", losses), ("hypothesis", hypothesis)):
            for name, value in values.items():
                self.writer.add_scalar(f"{prefix}/{name}", value.item(), global_step)

    def check_finite(self, losses: dict[str, torch.Tensor], global_step: int) -> None:
        """Stop the run with the loss's name and step when a loss is NaN or infinite. STOPPED in the run folder says
        where, so that an experiment grid counts the stop as that run's result rather than retrying it."""
        for name, value in losses.items():
            if not value.isfinite().all():
                record = {"step": global_step, "loss": name, "value": str(value.item())}
                write_json(os.path.join(self.dir, STOPPED), record)
                raise FloatingPointError(f"loss {name} became {value.item()} at step {global_step}; stopping. The last "
                                         f"checkpoint (if any) in {self.dir} is kept from before the failure.")

    def evaluation_due(self, global_step: int) -> bool:
        return (global_step + 1) % self.args.eval_frequency == 0

    def record_evaluation(self, step: int, returns: list[float], score: Callable[[float], float] | None = None) -> None:
        """One evaluation after ``step`` steps: TensorBoard, eval.csv (with ``score``, a normalised score of a
        return, its columns too) and the progress line."""
        self.eval_rows.append({"step": step, "returns": returns})
        self.writer.add_scalar("eval/episodic_return", np.mean(returns), step - 1)
        self.writer.add_scalar("eval/episodic_return_std", np.std(returns), step - 1)
        line = f"step={step} eval_return={np.mean(returns):.2f} +- {np.std(returns):.2f}"
        if score is not None:
            normalized = float(np.mean([score(x) for x in returns]))
            self.writer.add_scalar("eval/normalized_score", normalized, step - 1)
            line += f" normalized_score={normalized:.2f}"
        write_eval_csv(os.path.join(self.dir, EVAL_CSV), self.eval_rows, score=score)
        self.say(line)

    def checkpoint_due(self, global_step: int) -> bool:
        return bool(self.args.checkpoint_frequency) and (global_step + 1) % self.args.checkpoint_frequency == 0

    def model_state(self, networks: dict) -> dict:
        """The model file of ``networks`` (state dicts and tensors): with the script, its flags and the run's name."""
        return {"script": self.script, "args": dataclasses.asdict(self.args), "run_name": self.name, **networks}

    def save_checkpoint(self, step: int, state: dict, device: torch.device,
                        losses: dict[str, torch.Tensor] | None = None) -> None:
        """checkpoint.pt after ``step`` steps: ``state`` (networks, optimisers, replay buffer, envs, ...) with the
        evaluations so far and every random generator's state. Non-finite ``losses`` stop the run first, so that
        the checkpoint before them is kept."""
        if losses:
            self.check_finite(losses, step - 1)
        save_atomically({**self.model_state(state), "step": step, "eval_rows": self.eval_rows,
                         "rng": rng_state(device)}, os.path.join(self.dir, "checkpoint.pt"))

    def finish(self, networks: dict) -> None:
        """With --save-model, the model file of ``networks``; then the writer is closed."""
        if self.args.save_model:
            model_path = os.path.join(self.dir, f"{self.args.exp_name}.cleanrl_model")
            save_atomically(self.model_state(networks), model_path)
            print(f"model saved to {model_path}")
        self.writer.close()
