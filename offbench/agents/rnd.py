"""Random network distillation as a distance to a dataset.

    dist(x) = || f(x) - f'(x) ||_2

f' is a fixed, randomly initialized network and f a predictor trained to match it on
the dataset's inputs, so the error stays small near the data and grows away from it.
Burda et al., "Exploration by Random Network Distillation", ICLR 2019; used as a
distance to the dataset by Rezaeifar et al., "Offline RL as Anti-Exploration", AAAI 2022.

Generic on purpose: any input width, so DIQL feeds it concat(s, onehot(a)) and an
exploration bonus can feed it observations alone.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from offbench.agents.nets import mlp


def state_action_input(obs: Tensor, actions: Tensor, num_actions: int) -> Tensor:
    """concat(s, onehot(a)): the paper's conditioning of the RND networks on the action."""
    return torch.cat([obs, F.one_hot(actions, num_actions).to(obs.dtype)], dim=-1)


class RND(nn.Module):
    """Fixed random target f', trained predictor f, and an input normalizer (buffers)."""

    def __init__(self, in_dim: int, hidden: Sequence[int] = (256, 256), out_dim: int = 32,
                 stack_size: int | None = None) -> None:
        super().__init__()
        self.target = mlp(in_dim, out_dim, hidden, stack_size)
        self.target.requires_grad_(False)
        self.predictor = mlp(in_dim, out_dim, hidden, stack_size)
        self.register_buffer("mean", torch.zeros(in_dim))
        self.register_buffer("std", torch.ones(in_dim))

    def set_normalizer(self, mean: Tensor, std: Tensor) -> None:
        """Standardize inputs; tiny stds are floored so constant features stay finite."""
        self.mean.copy_(mean)
        self.std.copy_(std.clamp_min(1e-3))

    def forward(self, x: Tensor) -> Tensor:
        """Distance of each row of ``x`` to the training data: (N,), or (S, N) stacked."""
        z = (x - self.mean) / self.std
        return (self.predictor(z) - self.target(z)).norm(dim=-1)

    def loss(self, x: Tensor) -> Tensor:
        """Predictor regression loss: mean squared distance."""
        return self(x).pow(2).mean(-1)
