"""The ALH flags every script shares, which its Args takes from ``HypothesisArgs`` (--hypothesis, the paper's three
ablations, the authors' rollout, and the hypothesis model's sizes, rates and loss; --adaptive, online only, stays
in the online scripts); the one place that turns them into a hypothesis source: the hypothesis model (M, phi and
h_0 with their optimisers), a control's fixed h (--no-hypothesis --stand-in-hypothesis zero|constant,
``alh_wrappers.stand_in``), or None; the h an online agent acts on; and B_mini, the size of each localized
multiset."""

from dataclasses import dataclass
from typing import Literal

import torch

from alh_wrappers import HypothesisModel
from alh_wrappers.stand_in import StandInHypothesis, stand_in_source


@dataclass
class HypothesisArgs:
    hypothesis: bool = True
    """augment the actor and the critics with hypotheses (ALH); --no-hypothesis: the plain learner"""
    detach: bool = True
    """hypotheses fed to actor and critics carry no gradient; --no-detach is the ablation"""
    localization: bool = True
    """one localized hypothesis per batch sample; --no-localization: one M(o) per batch (ablation)"""
    adaptation: bool = True
    """evaluation adapts h' after every step; --no-adaptation keeps h_0 fixed (ablation)"""
    authors_rollout: bool = False
    """the authors' rollout: evaluation resets h' once, not per episode; online ALH-g acts on the last evaluation's
    h'"""
    hypothesis_dim: int = 64
    """size d_H of a hypothesis"""
    hypothesis_hidden_dim: int = 256
    """width H of the encoder M and the denoiser phi (the paper: 256 on MuJoCo, 64 on MultiNormEnv)"""
    hypothesis_learning_rate: float = 3e-4
    """Adam learning rate of M and phi"""
    h0_learning_rate: float = 3e-4
    """Adam learning rate of the global hypothesis h_0"""
    delta_mem: int = 10
    """one weak-model update every delta_mem agent updates (gradient steps)"""
    mini_batch_size: int | None = None
    """B_mini, size of each localized multiset (default: batch_size // 2)"""
    sigma: float = 1.0
    """weight of the diversity term of the weak-model loss"""
    hypothesis_noise_scale: float = 0.2
    """denoising noise std, as a fraction of each dimension's range within the set"""
    hypothesis_distance: Literal["mse", "l2"] = "mse"
    """D(o, h): 'mse' (the authors' code) or 'l2' (the paper's Eq. 4)"""


def uses_hypothesis(args) -> bool:
    """Whether the flags train a hypothesis model: --hypothesis, and not --bc-only (the offline script's BC)."""
    return args.hypothesis and not getattr(args, "bc_only", False)


def hypothesis_source(args, obs_dim: int, action_dim: int, device) -> HypothesisModel | StandInHypothesis | None:
    """What feeds the actor's and the critics' h under ``args``: a fresh HypothesisModel of the ALH flags (fused Adam,
    measured +16% on a plain TD3 update on CPU), a StandInHypothesis for --stand-in-hypothesis zero or constant (a
    field of td3_alh.py only), or None (plain agents, and the folded controls once started). Its random draws are the
    scripts' own: a script calls this where it always built its hypothesis model."""
    if uses_hypothesis(args):
        return HypothesisModel(obs_dim, action_dim, hypothesis_dim=args.hypothesis_dim,
                               hidden_dim=args.hypothesis_hidden_dim, learning_rate=args.hypothesis_learning_rate,
                               h0_learning_rate=args.h0_learning_rate, sigma=args.sigma,
                               noise_scale=args.hypothesis_noise_scale, distance=args.hypothesis_distance,
                               fused=True).to(device)
    source = stand_in_source(getattr(args, "stand_in_hypothesis", "none"), args.hypothesis_dim, args.seed, obs_dim,
                             action_dim)
    return None if source is None else source.to(device)


def mini_batch_size(batch_size: int, mini_batch: int | None) -> int:
    """B_mini: --mini-batch-size, or half the batch (the paper's Sec. 4.1)."""
    return batch_size // 2 if mini_batch is None else mini_batch


def acting_h(args, model, h_obs, last_h: torch.Tensor | None, device) -> torch.Tensor | None:
    """The h an online agent collects training data with, one row per env: ALH-a's (--adaptive) adaptive h' of the
    observations (``h_obs``); ALH-g's live h_0, or with --authors-rollout the h' the last evaluation left
    (``last_h``, once there is one); a control's fixed h (its h_0); None without hypotheses."""
    if args.adaptive:
        return torch.as_tensor(h_obs, dtype=torch.float32, device=device)
    if args.authors_rollout and last_h is not None:
        return last_h.to(device).expand(len(h_obs), -1)
    return None if model is None else model.h0.detach().expand(len(h_obs), -1)
