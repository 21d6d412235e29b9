"""The hypothesis model of ALH: encoder M, denoiser phi, global hypothesis h_0 (Sec. 3, App. B).

Everything here works on raw (s, a, r) tuples and knows nothing about the agent that uses it.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import torch
import torch.nn.functional as F
from torch import nn

NORM_EPS = 0.03


def normalize(x: torch.Tensor, eps: float = NORM_EPS) -> torch.Tensor:
    """x / max(|x|, eps) along the last dimension: the 'norm' of Eq. 6 as the authors wrote it."""
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp_min(eps)


def _mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(d_in, hidden), nn.Sigmoid(), nn.Linear(hidden, hidden), nn.Sigmoid(), nn.Linear(hidden, d_out)
    )


def _adam(params, lr: float, fused: bool | None) -> torch.optim.Adam:
    return torch.optim.Adam(params, lr=lr, fused=fused)


class HypothesisModel(nn.Module):
    """M, phi and h_0 with their two optimisers: the whole weak model of one agent.

    Args:
        obs_dim: size of the raw state s.
        action_dim: size of the action a.
        hypothesis_dim: d_H, size of a hypothesis h.
        hidden_dim: width H of M and phi (256 on MuJoCo, 64 on MultiNormEnv in the paper).
        learning_rate: Adam learning rate of M and phi.
        h0_learning_rate: Adam learning rate of h_0 (its own optimiser).
        sigma: weight of the diversity term that pushes local hypotheses away from h_0.
        noise_scale: denoising noise std as a fraction of each dimension's range within the set.
        norm_eps: eps of ``normalize`` for unit embeddings and the incremental rule.
        distance: ``"mse"`` (the authors' code: mean squared error over all entries) or ``"l2"``
            (Eq. 4: mean over tuples of the Euclidean norm of the reconstruction error).
        fused: passed to ``torch.optim.Adam``; ``None`` lets torch choose.

    Example:
        >>> model = HypothesisModel(obs_dim=1, action_dim=1, hidden_dim=64)
        >>> s, a, r = torch.rand(256, 1), torch.rand(256, 1), torch.rand(256)
        >>> losses = model.weak_model_update(s, a, r)  # one step of Eq. 5, then one of h_0
        >>> h = model.localized(s, a, r, mini_batch_size=128)  # (256, 64), one per sample
        >>> h.shape
        torch.Size([256, 64])
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hypothesis_dim: int = 64,
        hidden_dim: int = 256,
        learning_rate: float = 3e-4,
        h0_learning_rate: float = 3e-4,
        sigma: float = 1.0,
        noise_scale: float = 0.2,
        norm_eps: float = NORM_EPS,
        distance: str = "mse",
        fused: bool | None = None,
    ):
        super().__init__()
        for name, value in (("obs_dim", obs_dim), ("action_dim", action_dim),
                            ("hypothesis_dim", hypothesis_dim), ("hidden_dim", hidden_dim)):
            if not (isinstance(value, int) and value > 0):
                raise ValueError(f"{name} must be a positive integer, got {value!r}.")
        for name, value in (("learning_rate", learning_rate), ("h0_learning_rate", h0_learning_rate),
                            ("norm_eps", norm_eps)):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value!r}.")
        if sigma < 0 or noise_scale < 0:
            raise ValueError(f"sigma and noise_scale must be non-negative, got {sigma!r} and {noise_scale!r}.")
        if distance not in ("mse", "l2"):
            raise ValueError(f"distance must be 'mse' (authors' code) or 'l2' (Eq. 4), got {distance!r}.")
        self.obs_dim, self.action_dim, self.hypothesis_dim = obs_dim, action_dim, hypothesis_dim
        self.input_dim = obs_dim + action_dim + 1
        self.sigma, self.noise_scale, self.norm_eps, self.distance = sigma, noise_scale, norm_eps, distance
        self.encoder = _mlp(self.input_dim, hidden_dim, hypothesis_dim)
        self.denoiser = _mlp(self.input_dim + hypothesis_dim, hidden_dim, self.input_dim)
        self.h0 = nn.Parameter(torch.zeros(hypothesis_dim))
        self.optimizer = _adam(list(self.encoder.parameters()) + list(self.denoiser.parameters()),
                               learning_rate, fused)
        self.h0_optimizer = _adam([self.h0], h0_learning_rate, fused)

    @classmethod
    def for_env(cls, env: gym.Env | gym.vector.VectorEnv, **kwargs: Any) -> HypothesisModel:
        """A model sized for ``env`` (a single or a vector env with flat Box spaces)."""
        obs_space = getattr(env, "single_observation_space", env.observation_space)
        act_space = getattr(env, "single_action_space", env.action_space)
        for what, space in (("observation", obs_space), ("action", act_space)):
            if not (isinstance(space, gym.spaces.Box) and len(space.shape) == 1):
                raise TypeError(f"ALH needs a flat Box {what} space (s, a and r form one vector), got {space}.")
        return cls(obs_space.shape[0], act_space.shape[0], **kwargs)

    # ----------------------------------------------------------------------------------------
    # Hypotheses
    def tuples(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """x = [s, a, r] along the last dimension; r may lack its trailing size-1 dimension."""
        if r.dim() == s.dim() - 1:
            r = r.unsqueeze(-1)
        return torch.cat([s, a, r], dim=-1)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Unit embeddings normalize(M_elem(x)) of tuples x of shape (..., input_dim)."""
        if x.dim() > 1:
            return normalize(self.encoder(x), self.norm_eps)
        # One tuple, as in adaptive rollout at every env step: matrix-vector products cost half the
        # per-call overhead of the modules' batched path.
        for layer in self.encoder:
            x = torch.addmv(layer.bias, layer.weight, x) if isinstance(layer, nn.Linear) else layer(x)
        return normalize(x, self.norm_eps)

    def set_hypothesis(self, x: torch.Tensor) -> torch.Tensor:
        """M(o): mean of the unit embeddings over the set dimension -2 (not re-normalised).

        ``x`` is one set (n, input_dim) -> (d_H,), or a batch of sets (..., n, input_dim).
        """
        return self.encode(x).mean(dim=-2)

    def incremental(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """Eq. 6, M(o1 u o2) = normalize(M(o1) + M(o2)), with h = M(o1) and x the set o2.

        ``x`` may be a single tuple per hypothesis, shape (..., input_dim), as in adaptive
        rollout, or a set per hypothesis, shape (..., n, input_dim).
        """
        m = self.encode(x) if x.dim() == h.dim() else self.set_hypothesis(x)
        return normalize(h + m, self.norm_eps)

    def localization_indices(self, batch_size: int, mini_batch_size: int,
                             generator: torch.Generator | None = None) -> torch.Tensor:
        """Index matrix (B, B_mini) of the localized multisets: row i is i, then B_mini - 1 rows
        of the batch drawn uniformly with replacement. Every multiset contains its own sample."""
        if not 1 <= mini_batch_size <= batch_size:
            raise ValueError(f"mini_batch_size must be in [1, batch size {batch_size}], got {mini_batch_size}.")
        device = self.h0.device
        own = torch.arange(batch_size, device=device).unsqueeze(1)
        others = torch.randint(batch_size, (batch_size, mini_batch_size - 1), device=device, generator=generator)
        return torch.cat([own, others], dim=1)

    def localized(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, mini_batch_size: int,
                  indices: torch.Tensor | None = None, detach: bool = True,
                  localization: bool = True) -> torch.Tensor:
        """Localized hypotheses h'_i = M(o_i) of a batch (Sec. 3.2), shape (B, d_H).

        The B rows are embedded once; each h'_i is then the mean of the embeddings at the
        indices of o_i. This equals running M on every multiset (B x B_mini encoder rows, the
        authors' code) at 1/B_mini of the cost.

        Args:
            mini_batch_size: B_mini, the size of each multiset.
            indices: optional (B, B_mini) index matrix; drawn by ``localization_indices`` if None.
            detach: True (default): no gradient reaches M. False: the ``no-detach`` ablation.
            localization: False: the ``no-localization`` ablation, one M(o) of the whole batch
                repeated for every sample.
        """
        x = self.tuples(s, a, r)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not detach):
            embeddings = self.encode(x)
            if not localization:
                return embeddings.mean(dim=0, keepdim=True).expand(x.shape[0], -1)
            if indices is None:
                indices = self.localization_indices(x.shape[0], mini_batch_size)
            # One gather-and-sum kernel: no B x B count matrix to fill and multiply.
            return F.embedding_bag(indices, embeddings, mode="sum") / indices.shape[1]

    # ----------------------------------------------------------------------------------------
    # Weak-model learning
    def reconstruction_distance(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """D(o, h): error of phi recovering x from x + noise and one hypothesis h (Eq. 4).

        The noise is Gaussian with std noise_scale x (max - min) of each dimension within o.
        """
        spread = x.amax(dim=0) - x.amin(dim=0)
        noisy = x + torch.randn_like(x) * (self.noise_scale * spread)
        recovered = self.denoise(noisy, h)
        if self.distance == "mse":
            return F.mse_loss(recovered, x)
        return (recovered - x).norm(dim=-1).mean()

    def denoise(self, noisy: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """phi([noisy, h]) with the same h (d_H values) for every row of ``noisy``.

        h's part of phi's first layer is the same for every row: it is folded into that layer's
        bias, so [noisy, h] is never built and its h columns never multiplied B times."""
        first = self.denoiser[0]
        weight_x, weight_h = first.weight.split([self.input_dim, self.hypothesis_dim], dim=1)
        out = F.linear(noisy, weight_x, torch.addmv(first.bias, weight_h, h.reshape(-1)))
        for layer in self.denoiser[1:]:
            out = layer(out)
        return out

    def weak_model_update(self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor) -> dict[str, torch.Tensor]:
        """One weak-model step (Eq. 5) on the batch o = {(s, a, r)}, then one step of h_0.

        o is split at k ~ U{1..B-2} into o1 = o[:k] and o2 = o[k:] (a random split, since a
        replay batch is already in random order); h1 = M(o1), h2 = normalize(M(o2) + sg(h1));
        loss = D(o1, h1) + D(o, h2) - sigma (MSE(h1, sg(h0)) + MSE(h2, sg(h0))): the minus sign
        is the diversity term. One Adam step on M and phi; then one Adam step on h_0 alone on
        D(o, h_0) with fresh noise (phi gets no gradient from it).

        Returns detached scalar tensors (no host synchronisation): ``weak_model_loss``,
        ``distance_h1``, ``distance_h2``, ``diversity``, ``h0_distance``, ``h0_norm``.
        """
        x = self.tuples(s, a, r)
        batch_size = x.shape[0]
        if batch_size < 3:
            raise ValueError(f"weak_model_update needs a batch of at least 3 tuples, got {batch_size}.")
        # k is drawn on the CPU so that slicing needs no device synchronisation.
        k = int(torch.randint(1, batch_size - 1, (1,)))
        # M works on each tuple alone: one pass over o gives the unit embeddings of o1 and o2.
        embeddings = self.encode(x)
        h1 = embeddings[:k].mean(dim=0)
        h2 = normalize(embeddings[k:].mean(dim=0) + h1.detach(), self.norm_eps)
        h0 = self.h0.detach()
        distance_h1 = self.reconstruction_distance(x[:k], h1)
        distance_h2 = self.reconstruction_distance(x, h2)
        diversity = F.mse_loss(h1, h0) + F.mse_loss(h2, h0)
        loss = distance_h1 + distance_h2 - self.sigma * diversity
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()

        h0_distance = self.h0_update(x)
        return {
            "weak_model_loss": loss.detach(),
            "distance_h1": distance_h1.detach(),
            "distance_h2": distance_h2.detach(),
            "diversity": diversity.detach(),
            "h0_distance": h0_distance,
            "h0_norm": self.h0.detach().norm(),
        }

    def h0_update(self, x: torch.Tensor) -> torch.Tensor:
        """One Adam step of h_0 alone on D(x, h_0) with fresh noise; M and phi get no gradient.

        Returns D(x, h_0) before the step, detached."""
        distance = self.reconstruction_distance(x, self.h0)
        (self.h0.grad,) = torch.autograd.grad(distance, [self.h0])
        self.h0_optimizer.step()
        return distance.detach()

    # ----------------------------------------------------------------------------------------
    # Checkpointing
    def state_dict(self, *args, **kwargs) -> dict[str, Any]:
        """Parameters (M, phi, h_0) and both optimisers' state: all that training resumes from.

        Called by a parent module's ``state_dict`` (with a prefix or destination), it returns the
        parameters only, as any submodule does.
        """
        if args or kwargs:
            return super().state_dict(*args, **kwargs)
        return {
            "parameters": super().state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "h0_optimizer": self.h0_optimizer.state_dict(),
        }

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False):
        """Inverse of ``state_dict``; also accepts a parameters-only dict (optimisers untouched)."""
        if "parameters" not in state_dict:
            return super().load_state_dict(state_dict, strict=strict, assign=assign)
        result = super().load_state_dict(state_dict["parameters"], strict=strict, assign=assign)
        # deep copies: Adam would otherwise share its moment tensors with the source in memory
        self.optimizer.load_state_dict(copy.deepcopy(state_dict["optimizer"]))
        self.h0_optimizer.load_state_dict(copy.deepcopy(state_dict["h0_optimizer"]))
        return result
