"""The online scripts' replay buffer, preallocated on the training device."""

from __future__ import annotations

import numpy as np
import torch


class ReplayBuffer:
    """Preallocated on the training device: adding and sampling never allocate on the host. It stores the
    env's states without h' (scaled with --scale-bounded-obs); the hypotheses for training come from
    localization. A row holds a whole transition, its fields side by side, so that adding is one write and
    sampling one gather (the fields are views of it)."""

    def __init__(self, capacity, obs_dim, action_dim, device):
        self.capacity, self.pos, self.size = capacity, 0, 0
        self.fields = {"obs": obs_dim, "actions": action_dim, "rewards": 1, "next_obs": obs_dim, "dones": 1}
        self.columns, width = {}, 0
        for name, dim in self.fields.items():
            self.columns[name], width = slice(width, width + dim), width + dim
        self.rows = torch.zeros((capacity, width), dtype=torch.float32, device=device)

    def add(self, **rows):
        n = len(rows["obs"])
        idx = (self.pos + np.arange(n)) % self.capacity
        row = np.concatenate([np.asarray(rows[name], np.float32).reshape(n, -1) for name in self.fields], axis=1)
        self.rows[idx] = torch.as_tensor(row, device=self.rows.device)
        self.pos = (self.pos + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size):
        idx = torch.randint(self.size, (batch_size,), device=self.rows.device)
        batch = self.rows[idx]
        return {name: batch[:, columns] for name, columns in self.columns.items()}

    def stored(self, name):
        """The stored rows of one field (a view: (size, its width))."""
        return self.rows[: self.size, self.columns[name]]

    def map_states(self, fn):
        """Every stored state, obs and next_obs, replaced by ``fn`` of it (--normalize-obs fixing its statistics)."""
        for name in ("obs", "next_obs"):
            self.rows[: self.size, self.columns[name]] = fn(self.stored(name))

    def state_dict(self):
        return {"pos": self.pos, "size": self.size,
                # clone: a field's columns come out contiguous, without the rest of the preallocated rows
                "data": {name: self.rows[: self.size, self.columns[name]].cpu().clone() for name in self.fields}}

    def load_state_dict(self, state):
        self.pos, self.size = state["pos"], state["size"]
        for name, tensor in state["data"].items():
            self.rows[: self.size, self.columns[name]] = tensor.to(self.rows.device)
