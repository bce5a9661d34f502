"""Networks and target-network updates shared by every agent.

Every network can be built for one seed (``seeds=None``: plain ``nn.Linear`` layers on
``(B, in)`` inputs) or for ``S`` independent seeds at once (``seeds=S``: stacked
``(S, out, in)`` weights on ``(S, B, in)`` inputs, one ``baddbmm`` per layer). Slice ``i``
of a stacked layer has exactly the shape and meaning of the one-seed layer, so agent
code written with ``dim=-1`` reductions runs unchanged on both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn


class StackedLinear(nn.Module):
    """S independent ``nn.Linear`` layers applied as one batched matmul."""

    def __init__(self, seeds: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(seeds, out_dim, in_dim))
        self.bias = nn.Parameter(torch.empty(seeds, out_dim))
        bound = 1.0 / math.sqrt(in_dim) if in_dim > 0 else 0.0
        # nn.Linear's default init per slice (callers that need seed-exact init load it).
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        """(S, B, in) -> (S, B, out)."""
        return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight.transpose(1, 2))


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int] = (256, 256),
        seeds: int | None = None) -> nn.Sequential:
    """A ReLU MLP; ``hidden=()`` gives a single linear layer (the hand-computed tests use it).

    With ``seeds=S`` it is S independent MLPs evaluated together on ``(S, B, in)``.
    """
    def linear(i: int, o: int) -> nn.Module:
        return nn.Linear(i, o) if seeds is None else StackedLinear(seeds, i, o)

    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [linear(last, int(width)), nn.ReLU()]
        last = int(width)
    layers.append(linear(last, out_dim))
    return nn.Sequential(*layers)


def frozen_copy(net: nn.Module) -> nn.Module:
    """A copy that never receives gradients: the target network Q_hat."""
    import copy

    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


class FusedAdam(torch.optim.Adam):
    """torch's fused Adam, calling its kernel directly once every moment exists.

    ``Adam.step``'s Python wrapper (hooks, grad-scaler, capturable and device checks)
    costs ~130 us per call on CPU, more than the fused kernel itself at 2x256; this is
    the same kernel on the same state tensors, so ``state_dict`` and results are Adam's.
    Anything unusual (a closure, several groups, amsgrad, weight decay, a missing grad
    or moment) goes through ``Adam.step`` unchanged.
    """

    def step(self, closure=None):
        group = self.param_groups[0]
        params = group["params"]
        plain = (closure is None and len(self.param_groups) == 1 and group["fused"]
                 and not group["amsgrad"] and not group["maximize"]
                 and group["weight_decay"] == 0 and not torch.is_tensor(group["lr"]))
        states = [self.state.get(p) for p in params] if plain else []
        if not plain or not all(states) or any(p.grad is None for p in params):
            return super().step(closure)
        steps = [st["step"] for st in states]
        torch._foreach_add_(steps, 1)
        beta1, beta2 = group["betas"]
        torch._fused_adam_(
            params, [p.grad for p in params], [st["exp_avg"] for st in states],
            [st["exp_avg_sq"] for st in states], [], steps, amsgrad=False, lr=group["lr"],
            beta1=beta1, beta2=beta2, weight_decay=0.0, eps=group["eps"], maximize=False,
            grad_scale=None, found_inf=None,
        )
        return None


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam (Kingma & Ba, 2015); the fused kernel where torch has one (~25% faster on CPU).

    Adam is per element, so on stacked weights each seed keeps exactly its own moments.
    """
    params = list(params)
    try:
        return FusedAdam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source, in place (Lillicrap et al., 2016)."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


@torch.no_grad()
def hard_update(target: nn.Module, source: nn.Module) -> None:
    """target <- source (Mnih et al., 2015)."""
    torch._foreach_copy_(list(target.parameters()), list(source.parameters()))
