"""Model files (--save-model) opened: ``ModelFile``, the one loader of a script's model file, which the scripts'
--evaluate-model and ``load_model`` (the experiments' door: the case-study measures and value curves, the offline
collection) all use. It reads the file once (tensors only, ``weights_only=True``) in the current layout
(``current_layout``), with its flags, spaces, hypothesis source and input maps; the script builds its networks from
the file's flags and ``load``s the weights into them. ``online_entries``: what an online script writes beside its
networks."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from cleanrl_alh.plumbing.checkpoints import load_checkpoint, load_weights, saved_args
from cleanrl_alh.plumbing.checks import check_model_evaluation
from cleanrl_alh.plumbing.env_ids import check_env_spaces
from cleanrl_alh.plumbing.errors import ConfigError
from cleanrl_alh.plumbing.hypotheses import hypothesis_source
from cleanrl_alh.plumbing.minari_datasets import model_file_env
from cleanrl_alh.plumbing.obs_maps import ObsNormalization, run_inputs
from cleanrl_alh.plumbing.rules import EVAL_FIELDS

OLD_STAND_IN = "stand_in"  # where files before a8065e0's successor kept a stand-in h: inside every network


def current_layout(saved: dict) -> dict:
    """A model file's (or checkpoint's) entries in the current layout. Files written while a stand-in h was a buffer
    of the networks (td3_alh.py --stand-in-hypothesis zero|constant, up to a8065e0) keep it as "stand_in" in every
    network's state dict and no last evaluation's h': it becomes the file's hypothesis source, {"h0": h}, and its
    last_eval_h, as the current layout writes them. Other files are returned as they are."""
    networks = [key for key, value in saved.items() if isinstance(value, dict) and OLD_STAND_IN in value]
    if not networks:
        return saved
    h = saved[networks[0]][OLD_STAND_IN].reshape(-1)
    out = {**saved, **{key: {k: v for k, v in saved[key].items() if k != OLD_STAND_IN} for key in networks}}
    out["hypothesis_model"] = {"h0": h.clone()}
    if out.get("last_eval_h") is None:
        out["last_eval_h"] = h.clone()
    return out


def online_entries(outputs, model, inputs) -> dict:
    """What an online script's model file holds beside its networks: the h' its last evaluation ended with (an
    EvalOutputs'), its hypothesis source's parameters, and --normalize-obs's statistics (``inputs.obs``)."""
    entries = {"last_eval_h": outputs.last_h}
    if model is not None:
        entries["hypothesis_model"] = model.state_dict()
    if isinstance(inputs.obs, ObsNormalization):
        entries["obs_normalization"] = inputs.obs.state_dict()
    return entries


def unstacked(state_dict: dict, *names: str) -> dict:
    """The state dicts of the networks whose weights ``state_dict`` stacks on a leading dimension (index i: the
    network ``names[i]``), as the model file keeps them: one entry each."""
    return {name: {k: v[i].clone() for k, v in state_dict.items()} for i, name in enumerate(names)}


def stacked(saved: dict, *names: str) -> dict:
    """Inverse of ``unstacked``: the entries ``names`` of ``saved``, one state dict, stacked."""
    return {k: torch.stack([saved[name][k] for name in names]) for k in saved[names[0]]}


def read_model_file(path: str, script: str | None = None, required=("args", "actor")) -> dict:
    """The entries of the model file at ``path`` in the current layout, loaded once with weights_only=True; with
    ``script``, refused in one sentence unless that script wrote it (None: any agent script), or without an entry
    of ``required``."""
    return current_layout(load_checkpoint(path, script, required))


def evaluation_flags(args) -> dict:
    """The flags --evaluate-model takes from its command line (EVAL_FIELDS), after refusing any other flag given
    (``check_model_evaluation``): the file holds all the others."""
    check_model_evaluation(args)
    return {name: getattr(args, name) for name in EVAL_FIELDS}


def evaluation_mode(model, adaptation: bool) -> str:
    return "no hypothesis" if model is None else ("adaptive h'" if adaptation else "fixed h_0")


class ModelFile:
    """A model file of ``script`` (a path, or (its path, ``read_model_file``'s entries of it)) opened: ``args``, the
    file's own flags as ``args_class`` (``overrides`` replacing some: --evaluate-model's command line,
    ``evaluation_flags``); ``device`` (None: the GPU where one is available and ``args.cuda``, else the CPU);
    ``obs_dim`` and ``action_space``; ``model``, its hypothesis source loaded (a HypothesisModel, a stand-in's fixed
    h, or None) with ``h_dim`` the width the networks read; ``inputs``, its envs' kwargs and input maps (online
    files; an offline file has ``env_spec``, ``obs_mean`` and ``obs_std`` instead); ``last_eval_h``, the h' its last
    evaluation ended with. ``load(**networks)`` puts the file's weights into networks the script built from
    ``args`` (``learner``, e.g. "TD3", names who needs a Box action space)."""

    def __init__(self, source, args_class, script: str, learner: str, device=None, **overrides):
        self.path, self.entries = source if isinstance(source, tuple) else (source, None)
        self.script = script
        offline = "dataset_id" in {field.name for field in dataclasses.fields(args_class)}
        required = ("args", "actor", "obs_mean", "obs_std", "dataset_id") if offline else ("args", "actor")
        if self.entries is None:
            self.entries = read_model_file(self.path, script, required)
        elif self.entries.get("script") != script:
            raise ConfigError(f"{self.path!r} is not a {script}.py model file; was it written by another script?")
        self.args = args = saved_args(args_class, self.entries, **overrides)
        cuda = torch.cuda.is_available() and args.cuda
        self.device = torch.device(device or ("cuda" if cuda else "cpu"))
        if offline:  # an offline file: its evaluation env and its state statistics
            self.obs_mean, self.obs_std = self.entries["obs_mean"].numpy(), self.entries["obs_std"].numpy()
            self.obs_dim = self.obs_mean.shape[0]
            self.env_spec, self.action_space = model_file_env(self.path, self.entries, self.obs_dim)
            self.inputs = None
        else:
            obs_space, self.action_space = check_env_spaces(args.env_id, learner, args.bias_scheme)
            self.obs_dim = obs_space.shape[0]
            self.inputs = run_inputs(obs_space, args, self.entries.get("obs_normalization"))
        self.model = hypothesis_source(args, self.obs_dim, self.action_space.shape[0], self.device)
        self.h_dim = 0 if self.model is None else args.hypothesis_dim
        self.last_eval_h = self.entries.get("last_eval_h")
        self.load(hypothesis_model=self.model)

    def load(self, **networks: torch.nn.Module | None) -> ModelFile:
        """Each network's weights from the file's entry of its name (None: skipped), onto ``device``; each becomes an
        attribute (``file.actor``), and the critics (qf1, qf2) are also ``critics``, in order. Returns the file."""
        for module in networks.values():
            if module is not None:
                module.to(self.device)
        load_weights(self.path, self.script, self.entries, networks)
        self.__dict__.update(networks)
        self.critics = [module for key, module in vars(self).items() if key in ("qf1", "qf2")]
        return self

    def report(self, returns: list[float]) -> list[float]:
        """Print the evaluation's line: mean and std return (and, for a dataset with reference scores, the normalised
        score)."""
        what = self.entries["dataset_id"] if "dataset_id" in self.entries else self.args.env_id
        line = (f"{self.path}: {what}, {len(returns)} episodes, {evaluation_mode(self.model, self.args.adaptation)}: "
                f"mean return {np.mean(returns):.2f} +- {np.std(returns):.2f}")
        low, high = self.entries.get("ref_min_score"), self.entries.get("ref_max_score")
        if low is not None and high is not None and low != high:
            line += f", normalized score {np.mean([100.0 * (x - low) / (high - low) for x in returns]):.2f}"
        print(line)
        return returns

