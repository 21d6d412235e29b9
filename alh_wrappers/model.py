"""The hypothesis model of ALH: encoder M, denoiser phi, global hypothesis h_0 (Sec. 3, App. B).

Everything here works on raw (s, a, r) tuples and knows nothing about the agent that uses it.
"""

from __future__ import annotations

import copy
import operator
import os
from typing import Any

import gymnasium as gym
import numpy as np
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


def _as_tensor(name: str, value: Any, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``value`` as a tensor of ``dtype`` on ``device``: the tensor contract of HypothesisModel.

    A tensor must be so already and is returned as it is (two comparisons, no copy): a silent copy at
    every update would hide in the scripts' hot path. A numpy array of numbers is converted, a copy that
    it needs anyway to reach the device. Anything else: TypeError (type, dtype) or ValueError (device)."""
    if isinstance(value, torch.Tensor):
        if value.dtype != dtype:
            raise TypeError(f"{name} must be a {dtype} tensor (or a numpy array), got a {value.dtype} tensor: "
                            f"convert it with .to({dtype}).")
        if value.device != device:
            raise ValueError(f"{name} must be on the model's device {device}, got a tensor on {value.device}: "
                             f"move it with .to({str(device)!r}) (numpy arrays are moved for you).")
        return value
    kinds = "fiu" if dtype.is_floating_point else "iu"  # numpy dtype kinds: float, int, unsigned int
    if isinstance(value, np.ndarray) and value.dtype.kind in kinds:
        # ascontiguousarray: torch refuses negative strides (a reversed view); it copies only such arrays
        return torch.as_tensor(np.ascontiguousarray(value), dtype=dtype, device=device)
    what = f"a numpy array of {value.dtype}" if isinstance(value, np.ndarray) else type(value).__name__
    expected = "numbers" if dtype.is_floating_point else "integers"
    raise TypeError(f"{name} must be a {dtype} tensor or a numpy array of {expected}, got {what}.")


def _integer(name: str, value: Any) -> int:
    try:
        return operator.index(value)  # ints and numpy integers, not floats
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {value!r}.") from None


def _check_mini_batch_size(batch_size: Any, mini_batch_size: Any) -> tuple[int, int]:
    batch_size, mini_batch_size = _integer("batch_size", batch_size), _integer("mini_batch_size", mini_batch_size)
    if not 1 <= mini_batch_size <= batch_size:
        raise ValueError(f"mini_batch_size must be in [1, batch size {batch_size}], got {mini_batch_size}.")
    return batch_size, mini_batch_size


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

    Tensor contract of the methods that take data (``tuples``, ``encode``, ``set_hypothesis``,
    ``incremental``, ``localized``, ``weak_model_update``): every array is a tensor of the model's dtype
    (float32) on the model's device, or a numpy array of numbers, which is converted to that (float64
    included). A tensor of another dtype or on another device is refused rather than copied, since a
    silent copy at every update would hide in the hot path, and so is every wrong shape: one TypeError
    (type, dtype) or ValueError (shape, device) that names the argument and what it expects. The
    building blocks ``reconstruction_distance``, ``denoise`` and ``h0_update`` take ``tuples()``'s
    output unchecked. Outputs are tensors on the model's device. docs/plugin.md lists every shape.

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
        # A copy in another process (an AsyncVectorEnv worker's) never sees training: the wrapper checks this.
        self.process_id = os.getpid()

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
    # Inputs
    def _inputs(self, dtype: torch.dtype | None = None, **values: Any) -> list[torch.Tensor]:
        """Each named value as a tensor of ``dtype`` (default: the model's, float32) on the model's device."""
        h0 = self.h0  # read once: a module attribute costs more than all the checks below
        dtype, device = dtype or h0.dtype, h0.device
        return [_as_tensor(name, value, dtype, device) for name, value in values.items()]

    def _tuple_input(self, x: Any, set_dims: int = 0) -> torch.Tensor:
        """``x`` as tuples of shape (..., input_dim) with at least ``set_dims`` dimensions before input_dim."""
        (x,) = self._inputs(x=x)
        if x.dim() < 1 + set_dims or x.shape[-1] != self.input_dim:
            expected = "".join(["..., ", *["n, "] * set_dims, str(self.input_dim)])
            raise ValueError(f"x must have shape ({expected}), tuples [s, a, r] of |s| + |a| + 1 = "
                             f"{self.input_dim} values, got {tuple(x.shape)}.")
        return x

    # ----------------------------------------------------------------------------------------
    # Hypotheses
    def tuples(self, s: Any, a: Any, r: Any) -> torch.Tensor:
        """x = [s, a, r] of B tuples, shape (B, input_dim), from s (B, |s|), a (B, |a|) and r (B,) or (B, 1).

        s, a and r follow the tensor contract of the class: tensors of the model's dtype on its device, or
        numpy arrays of numbers, which are converted."""
        s, a, r = self._inputs(s=s, a=a, r=r)
        if s.dim() != 2 or s.shape[1] != self.obs_dim:
            raise ValueError(f"s must have shape (B, {self.obs_dim}), B states of |s| = {self.obs_dim} "
                             f"values (the env's s without h'), got {tuple(s.shape)}.")
        batch_size = s.shape[0]
        if a.shape != (batch_size, self.action_dim):
            raise ValueError(f"a must have shape (B, {self.action_dim}) = ({batch_size}, {self.action_dim}) "
                             f"for the {batch_size} states of s, got {tuple(a.shape)}.")
        if r.shape not in ((batch_size,), (batch_size, 1)):
            raise ValueError(f"r must have shape (B,) or (B, 1) = ({batch_size},) or ({batch_size}, 1) for the "
                             f"{batch_size} states of s, got {tuple(r.shape)}.")
        return torch.cat([s, a, r.unsqueeze(1) if r.dim() == 1 else r], dim=1)

    def encode(self, x: Any) -> torch.Tensor:
        """Unit embeddings normalize(M_elem(x)) of tuples x of shape (..., input_dim), e.g. ``tuples()``."""
        return self._encode(self._tuple_input(x))

    def _encode(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() > 1:
            return normalize(self.encoder(x), self.norm_eps)
        # One tuple, as in adaptive rollout at every env step: matrix-vector products cost half the
        # per-call overhead of the modules' batched path.
        for layer in self.encoder:
            x = torch.addmv(layer.bias, layer.weight, x) if isinstance(layer, nn.Linear) else layer(x)
        return normalize(x, self.norm_eps)

    def set_hypothesis(self, x: Any) -> torch.Tensor:
        """M(o): mean of the unit embeddings over the set dimension -2 (not re-normalised).

        ``x`` is one set (n, input_dim) -> (d_H,), or a batch of sets (..., n, input_dim).
        """
        return self._encode(self._tuple_input(x, set_dims=1)).mean(dim=-2)

    def incremental(self, h: Any, x: Any) -> torch.Tensor:
        """Eq. 6, M(o1 u o2) = normalize(M(o1) + M(o2)), with h = M(o1) of shape (..., d_H) and x the set o2.

        ``x`` may be a single tuple per hypothesis, shape (..., input_dim), as in adaptive
        rollout, or a set per hypothesis, shape (..., n, input_dim), with h's leading dimensions.
        """
        h, x = self._inputs(h=h, x=x)
        if h.dim() < 1 or h.shape[-1] != self.hypothesis_dim:
            raise ValueError(f"h must have shape (..., {self.hypothesis_dim}), hypotheses of d_H = "
                             f"{self.hypothesis_dim} values, got {tuple(h.shape)}.")
        lead = tuple(h.shape)[:-1]
        if (x.dim() not in (h.dim(), h.dim() + 1) or tuple(x.shape)[: len(lead)] != lead
                or x.shape[-1] != self.input_dim):
            dims = "".join(f"{n}, " for n in lead)
            raise ValueError(f"x must be one tuple per hypothesis, shape ({dims}{self.input_dim}), or one set per "
                             f"hypothesis, shape ({dims}n, {self.input_dim}), for h of shape {tuple(h.shape)}, "
                             f"got {tuple(x.shape)}.")
        m = self._encode(x)
        if x.dim() > h.dim():
            m = m.mean(dim=-2)
        return normalize(h + m, self.norm_eps)

    def localization_indices(self, batch_size: int, mini_batch_size: int,
                             generator: torch.Generator | None = None) -> torch.Tensor:
        """Index matrix (B, B_mini), int64 on the model's device, of the localized multisets: row i is i,
        then B_mini - 1 rows of the batch drawn uniformly with replacement. Every multiset contains its own
        sample. Both sizes must be integers with 1 <= B_mini <= B."""
        batch_size, mini_batch_size = _check_mini_batch_size(batch_size, mini_batch_size)
        device = self.h0.device
        own = torch.arange(batch_size, device=device).unsqueeze(1)
        others = torch.randint(batch_size, (batch_size, mini_batch_size - 1), device=device, generator=generator)
        return torch.cat([own, others], dim=1)

    def localized(self, s: Any, a: Any, r: Any, mini_batch_size: int,
                  indices: Any = None, detach: bool = True,
                  localization: bool = True) -> torch.Tensor:
        """Localized hypotheses h'_i = M(o_i) of a batch (Sec. 3.2), shape (B, d_H).

        The B rows are embedded once; each h'_i is then the mean of the embeddings at the
        indices of o_i. This equals running M on every multiset (B x B_mini encoder rows, the
        authors' code) at 1/B_mini of the cost.

        Args:
            s, a, r: the batch, as for ``tuples``: (B, |s|), (B, |a|), (B,) or (B, 1).
            mini_batch_size: B_mini, the size of each multiset, in [1, B].
            indices: optional (B, B_mini) index matrix, an int64 tensor on the model's device or a numpy
                integer array, with values in [0, B) (not checked: that would wait for the device);
                drawn by ``localization_indices`` if None.
            detach: True (default): no gradient reaches M. False: the ``no-detach`` ablation.
            localization: False: the ``no-localization`` ablation, one M(o) of the whole batch
                repeated for every sample (``mini_batch_size`` and ``indices`` are then unused).
        """
        x = self.tuples(s, a, r)
        batch_size = x.shape[0]
        if localization:
            batch_size, mini_batch_size = _check_mini_batch_size(batch_size, mini_batch_size)
            if indices is None:
                indices = self.localization_indices(batch_size, mini_batch_size)
            else:
                (indices,) = self._inputs(torch.int64, indices=indices)
                if indices.shape != (batch_size, mini_batch_size):
                    raise ValueError(f"indices must have shape (B, mini_batch_size) = ({batch_size}, "
                                     f"{mini_batch_size}), got {tuple(indices.shape)}.")
        with torch.set_grad_enabled(torch.is_grad_enabled() and not detach):
            embeddings = self._encode(x)
            if not localization:
                return embeddings.mean(dim=0, keepdim=True).expand(batch_size, -1)
            # One gather-and-sum kernel: no B x B count matrix to fill and multiply.
            return F.embedding_bag(indices, embeddings, mode="sum") / mini_batch_size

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

    def weak_model_update(self, s: Any, a: Any, r: Any) -> dict[str, torch.Tensor]:
        """One weak-model step (Eq. 5) on the batch o = {(s, a, r)}, then one step of h_0.

        s, a and r are as for ``tuples``, (B, |s|), (B, |a|), (B,) or (B, 1), with B >= 3.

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
        embeddings = self._encode(x)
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
    def optimizer_state_dict(self) -> dict[str, Any]:
        """The states of both optimisers (M and phi's, h_0's): with ``state_dict`` (the parameters), all that
        training resumes from."""
        return {"optimizer": self.optimizer.state_dict(), "h0_optimizer": self.h0_optimizer.state_dict()}

    def load_optimizer_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of ``optimizer_state_dict``."""
        # deep copies: Adam would otherwise share its moment tensors with the source in memory
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))
        self.h0_optimizer.load_state_dict(copy.deepcopy(state["h0_optimizer"]))

    def load_state_dict(self, state_dict: dict[str, Any], strict: bool = True, assign: bool = False):
        """torch's ``load_state_dict``; it also takes the layout of files written before ``state_dict`` kept torch's
        contract ({"parameters", "optimizer", "h0_optimizer"}), whose optimiser states it loads too."""
        if "parameters" not in state_dict:
            return super().load_state_dict(state_dict, strict=strict, assign=assign)
        result = super().load_state_dict(state_dict["parameters"], strict=strict, assign=assign)
        self.load_optimizer_state_dict(state_dict)
        return result
