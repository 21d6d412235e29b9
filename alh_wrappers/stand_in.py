"""Stand-in hypotheses, the controls that give a plain agent ALH's input width without a hypothesis model, each a
hypothesis source of its own beside ``HypothesisModel``:

- 'zero' and 'constant': a ``StandInHypothesis``, an object with the hypothesis model's interface whose every
  hypothesis is one fixed h: h = 0 (the plain agent's functions; only the first layers' initial weights are drawn for
  more inputs), or one random unit vector that never changes (a hypothesis that is a constant). An agent reads it as it
  reads a hypothesis model: its h_0, its localized h of a batch and its adaptive h' are all that h, and it never learns.
- 'start-only' and 'bias-step', which take the constant h apart: the networks are drawn as the constant h's, then its
  first layers W [s, h] + b are folded into plain layers with the bias b + W_h h (``fold_constant_h``), so that only
  the start is the constant h's; 'bias-step' also gives the folded biases k = 1 + sum |h_i| times the learning rate
  (``bias_step_groups``), as fast as W_h h + b moves under Adam. After the start they are plain agents: no source.

Example:
    >>> h = stand_in_hypothesis("constant", hypothesis_dim=4, seed=1)
    >>> h.shape, round(float(h.norm()), 6)
    (torch.Size([1, 4]), 1.0)
    >>> source = StandInHypothesis(h, obs_dim=1, action_dim=1)
    >>> torch.equal(source.localized(torch.zeros(3, 1), torch.zeros(3, 1), torch.zeros(3), 2), h.expand(3, -1))
    True
    >>> layer = torch.nn.Linear(1 + 4, 3)
    >>> x = torch.rand(2, 1)
    >>> wide = layer(torch.cat([x, h.expand(2, -1)], 1))
    >>> fold_constant_h([layer], state_dim=1, h=h)
    >>> layer.weight.shape, torch.allclose(layer(x), wide)
    (torch.Size([3, 1]), True)
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from torch import nn

Kind = Literal["none", "zero", "constant", "start-only", "bias-step"]
SOURCES = ("zero", "constant")  # the controls that feed a fixed h for the whole run
FOLDED = ("start-only", "bias-step")  # the controls whose networks are plain-width, started from a constant h's


def stand_in_hypothesis(kind: Kind, hypothesis_dim: int, seed: int) -> torch.Tensor | None:
    """None for 'none'; a (1, hypothesis_dim) h = 0 for 'zero'; for the others one unit vector drawn from its own
    generator seeded with ``seed``, so that the global random streams (and every initial weight drawn after) are
    those of 'zero'."""
    if kind == "none":
        return None
    if kind == "zero":
        return torch.zeros(1, hypothesis_dim)
    h = torch.randn(1, hypothesis_dim, generator=torch.Generator().manual_seed(seed))
    return h / torch.linalg.vector_norm(h)


class StandInHypothesis(nn.Module):
    """A hypothesis source with HypothesisModel's interface (what the agent scripts and HypothesisObservationWrapper
    call) whose every hypothesis is the fixed ``h`` (shape (d_H,) or (1, d_H)): ``h0``, ``localized`` (one row per
    sample), ``incremental`` (h' never moves); ``weak_model_update`` learns nothing and its optimisers have no
    state. ``h0`` is a buffer, so that ``state_dict`` (a model file's "hypothesis_model") keeps h."""

    def __init__(self, h: torch.Tensor, obs_dim: int, action_dim: int):
        super().__init__()
        self.register_buffer("h0", h.detach().reshape(-1).clone())
        self.obs_dim, self.action_dim, self.hypothesis_dim = obs_dim, action_dim, self.h0.shape[0]

    def incremental(self, h: Any, x: Any) -> torch.Tensor:
        return self.h0.clone()

    def localization_indices(self, batch_size: int, mini_batch_size: int, generator=None) -> None:
        return None

    def localized(self, s: Any, a: Any, r: Any, mini_batch_size: int, indices: Any = None, detach: bool = True,
                  localization: bool = True) -> torch.Tensor:
        return self.h0.expand(len(s), -1)

    def weak_model_update(self, s: Any, a: Any, r: Any) -> dict[str, torch.Tensor]:
        return {}

    def optimizer_state_dict(self) -> dict:
        return {}

    def load_optimizer_state_dict(self, state: dict) -> None:
        pass


def stand_in_source(kind: Kind, hypothesis_dim: int, seed: int, obs_dim: int,
                    action_dim: int) -> StandInHypothesis | None:
    """The hypothesis source of --stand-in-hypothesis ``kind``: a StandInHypothesis for 'zero' and 'constant', None
    for the others (the folded controls are plain agents once started)."""
    if kind not in SOURCES:
        return None
    return StandInHypothesis(stand_in_hypothesis(kind, hypothesis_dim, seed), obs_dim, action_dim)


def fold_into_bias(weight: torch.Tensor, bias: torch.Tensor, columns: slice,
                   h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A first layer W x + b whose inputs ``columns`` always hold the constant ``h`` (shape (1, d_H)), as the layer of
    the other inputs that computes the same: (W without those columns, b + W[:, columns] h). ``weight`` may stack
    several layers' weights on a leading dimension, (n, out, in) with ``bias`` (n, out)."""
    folded_bias = bias + weight[..., columns] @ h.reshape(-1).to(weight)
    kept = torch.cat([weight[..., : columns.start], weight[..., columns.stop:]], dim=-1)
    return kept, folded_bias


@torch.no_grad()
def fold_constant_h(layers, state_dim: int, h: torch.Tensor) -> None:
    """'start-only' and 'bias-step': each first layer of ``layers`` (modules with ``weight`` and ``bias``, whose inputs
    [s, h, ...] put h's d_H columns after the ``state_dim`` columns of s), in place, as the layer without the h columns
    that computes the same for the constant ``h``: W_h h folded into the bias (``fold_into_bias``). Draws no random
    numbers."""
    columns = slice(state_dim, state_dim + h.shape[-1])
    for layer in layers:
        weight, bias = fold_into_bias(layer.weight, layer.bias, columns, h)
        layer.weight = nn.Parameter(weight)
        layer.bias.copy_(bias)
        if isinstance(layer, nn.Linear):
            layer.in_features = weight.shape[-1]


def bias_step_factor(h: torch.Tensor) -> float:
    """k = 1 + sum_i |h_i|: how much faster W_h h + b moves under Adam than b alone. W_h's column i gets the bias's
    gradient times h_i, so Adam, which divides each weight's step by its own gradient's scale, moves it by the bias's
    step times sign(h_i) (up to its epsilon), and W_h h by the bias's step times sum_i |h_i|."""
    return 1.0 + float(h.abs().sum())


def bias_step_groups(params: list, first_bias: torch.Tensor, learning_rate: float, h: torch.Tensor) -> list[dict]:
    """'bias-step': Adam's parameter groups of ``params``, all at ``learning_rate`` but the folded ``first_bias`` at
    k = bias_step_factor(h) times it, the rate at which W_h h + b moves in the constant-h agent."""
    rest = [p for p in params if p is not first_bias]
    return [{"params": rest}, {"params": [first_bias], "lr": bias_step_factor(h) * learning_rate}]
