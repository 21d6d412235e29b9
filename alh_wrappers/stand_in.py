"""Stand-in hypotheses, for the controls that give a plain agent ALH's input width without a hypothesis model: h = 0
(the plain agent's functions, only the first layers' initial weights are drawn for more inputs), or one random unit
vector that never changes (a hypothesis that is a constant); and the two controls that take a constant h apart,
'start-only' (the constant h's first layer W [s, h] + b folded into a plain layer with the bias b + W_h h, so that
only the start is the constant h's) and 'bias-step' (the same, with the folded bias learning k = 1 + sum |h_i| times
as fast, as W_h h + b does under Adam).

Example:
    >>> h = stand_in_hypothesis("constant", hypothesis_dim=4, seed=1)
    >>> h.shape, round(float(h.norm()), 6)
    (torch.Size([1, 4]), 1.0)
    >>> weight, bias = torch.ones(3, 1 + 4), torch.zeros(3)
    >>> folded_weight, folded_bias = fold_into_bias(weight, bias, slice(1, 5), h)
    >>> folded_weight.shape, torch.allclose(folded_bias, weight[:, 1:] @ h[0])
    (torch.Size([3, 1]), True)
"""

from __future__ import annotations

from typing import Literal

import torch

Kind = Literal["none", "zero", "constant", "start-only", "bias-step"]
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


def fold_into_bias(weight: torch.Tensor, bias: torch.Tensor, columns: slice,
                   h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A first layer W x + b whose inputs ``columns`` always hold the constant ``h`` (shape (1, d_H)), as the layer of
    the other inputs that computes the same: (W without those columns, b + W[:, columns] h). ``weight`` may stack
    several layers' weights on a leading dimension, (n, out, in) with ``bias`` (n, out)."""
    folded_bias = bias + weight[..., columns] @ h.reshape(-1).to(weight)
    kept = torch.cat([weight[..., : columns.start], weight[..., columns.stop:]], dim=-1)
    return kept, folded_bias


def bias_step_factor(h: torch.Tensor) -> float:
    """k = 1 + sum_i |h_i|: how much faster W_h h + b moves under Adam than b alone. W_h's column i gets the bias's
    gradient times h_i, so Adam, which divides each weight's step by its own gradient's scale, moves it by the bias's
    step times sign(h_i) (up to its epsilon), and W_h h by the bias's step times sum_i |h_i|."""
    return 1.0 + float(h.abs().sum())
