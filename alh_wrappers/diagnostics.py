"""How much a hypothesis model's hypotheses vary: whether M's sigmoid units saturate on the tuples it reads, how far
its unit embeddings spread, and how far the localized h, the adaptive h' and h_0 lie from each other.

A model whose embeddings are the same for every tuple gives the same localized h to every sample and an h' that
never moves: its hypothesis is a constant, whatever the agent does with it. These measures tell such a model
from one whose hypotheses carry the tuples they were built from.

Example:
    >>> import torch
    >>> model = HypothesisModel(obs_dim=1, action_dim=1, hidden_dim=8)
    >>> x = torch.rand(32, 3)
    >>> m = embedding_measures(model, x)
    >>> sorted(m)
    ['embedding_max_distance', 'embedding_mean_norm', 'saturated_share', 'saturated_units']
"""

from __future__ import annotations

import math

import torch

from alh_wrappers.model import HypothesisModel

SATURATION = 5.0  # |z| above which a sigmoid's slope is below 0.0067, 1/37 of its slope at 0


def spread(vectors: torch.Tensor) -> dict[str, float]:
    """Of N vectors (N, d): the norm of their mean, the root mean square distance to that mean, and the largest
    distance between two of them (0, 0 for N identical vectors)."""
    vectors = vectors.detach().double()
    mean = vectors.mean(dim=0)
    return {"mean_norm": float(torch.linalg.vector_norm(mean)),
            "rms_to_mean": float(torch.linalg.vector_norm(vectors - mean, dim=1).pow(2).mean().sqrt()),
            "max_distance": float(torch.cdist(vectors, vectors).max())}


@torch.no_grad()
def embedding_measures(model: HypothesisModel, x: torch.Tensor) -> dict[str, float]:
    """Of M on the tuples ``x`` (N, input_dim), as M reads them (the states on M's input scale):

    - saturated_share: the share of (first-layer unit, tuple) pairs whose pre-activation |z| exceeds SATURATION;
    - saturated_units: the share of first-layer units saturated on every tuple of ``x``;
    - embedding_mean_norm: the norm of the mean unit embedding (1 when every tuple has the same embedding);
    - embedding_max_distance: the largest distance between two tuples' unit embeddings (0 then; at most 2)."""
    x = model._tuple_input(x)
    saturated = model.encoder[0](x).abs() > SATURATION
    e = spread(model.encode(x))
    return {"saturated_share": float(saturated.double().mean()),
            "saturated_units": float(saturated.all(dim=0).double().mean()),
            "embedding_mean_norm": e["mean_norm"], "embedding_max_distance": e["max_distance"]}


def angle_degrees(u: torch.Tensor, v: torch.Tensor) -> float:
    """The angle between two vectors, in degrees (nan when either is 0)."""
    u, v = u.detach().double().reshape(-1), v.detach().double().reshape(-1)
    norms = float(torch.linalg.vector_norm(u) * torch.linalg.vector_norm(v))
    if norms == 0:
        return math.nan
    return math.degrees(math.acos(max(-1.0, min(1.0, float(u @ v) / norms))))


@torch.no_grad()
def hypothesis_measures(model: HypothesisModel, grid: torch.Tensor, batch: torch.Tensor, mini_batch_size: int,
                        episodes_h: list[torch.Tensor], generator: torch.Generator | None = None) -> dict[str, float]:
    """Every measure of one model, as M reads its tuples:

    - ``embedding_measures`` over ``grid`` (tuples spanning the state and action range);
    - localized_*: the ``spread`` of the localized h of a replay ``batch`` of tuples (B, input_dim), multisets of
      ``mini_batch_size`` drawn with ``generator``;
    - adaptive_*: the ``spread`` of h' along each evaluation episode of ``episodes_h`` (one (T, d_H) tensor an
      episode, the h' each action was chosen with, the first being h_0), averaged over the episodes;
      adaptive_later_*: the same without the first (how far h' moves once it has left h_0); adaptive_all_*: over
      all their steps;
    - h0_norm, and h0_angle_to_localized: the angle (degrees) between h_0, where rollout and evaluation start,
      and the mean localized h, what training feeds."""
    batch = model._tuple_input(batch)
    s, a, r = batch.split([model.obs_dim, model.action_dim, 1], dim=1)
    indices = model.localization_indices(len(batch), mini_batch_size, generator)
    localized = model.localized(s, a, r, mini_batch_size, indices)
    out = embedding_measures(model, grid)
    out.update({f"localized_{k}": v for k, v in spread(localized).items()})
    per_episode = [spread(h) for h in episodes_h]
    out.update({f"adaptive_{k}": sum(s[k] for s in per_episode) / len(per_episode) for k in per_episode[0]})
    later = [spread(h[1:]) for h in episodes_h if len(h) > 1]
    out.update({f"adaptive_later_{k}": sum(s[k] for s in later) / len(later) for k in later[0]} if later else {})
    out.update({f"adaptive_all_{k}": v for k, v in spread(torch.cat(episodes_h)).items()})
    out["h0_norm"] = float(torch.linalg.vector_norm(model.h0.double()))
    out["h0_angle_to_localized"] = angle_degrees(model.h0, localized.mean(dim=0))
    return out
