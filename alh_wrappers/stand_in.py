"""Stand-in hypotheses, for the controls that give a plain agent ALH's input width without a hypothesis model: h = 0
(the plain agent's functions, only the first layers' initial weights are drawn for more inputs), or one random unit
vector that never changes (a hypothesis that is a constant).

Example:
    >>> h = stand_in_hypothesis("constant", hypothesis_dim=4, seed=1)
    >>> h.shape, round(float(h.norm()), 6)
    (torch.Size([1, 4]), 1.0)
"""

from __future__ import annotations

from typing import Literal

import torch

Kind = Literal["none", "zero", "constant"]


def stand_in_hypothesis(kind: Kind, hypothesis_dim: int, seed: int) -> torch.Tensor | None:
    """None for 'none'; a (1, hypothesis_dim) h = 0 for 'zero'; for 'constant' one unit vector drawn from its own
    generator seeded with ``seed``, so that the global random streams (and every initial weight drawn after) are
    those of 'zero'."""
    if kind == "none":
        return None
    if kind == "zero":
        return torch.zeros(1, hypothesis_dim)
    h = torch.randn(1, hypothesis_dim, generator=torch.Generator().manual_seed(seed))
    return h / torch.linalg.vector_norm(h)
