"""Networks and target-network updates shared by every agent."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int] = (256, 256)) -> nn.Sequential:
    """A ReLU MLP; ``hidden=()`` gives a single linear layer (the hand-computed tests use it)."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [nn.Linear(last, int(width)), nn.ReLU()]
        last = int(width)
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


def frozen_copy(net: nn.Module) -> nn.Module:
    """A copy that never receives gradients: the target network Q_hat."""
    import copy

    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam (Kingma & Ba, 2015); the fused kernel where torch has one (~25% faster on CPU)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source, in place (Lillicrap et al., 2016)."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


@torch.no_grad()
def hard_update(target: nn.Module, source: nn.Module) -> None:
    """target <- source (Mnih et al., 2015)."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.copy_(s)
