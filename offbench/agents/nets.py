"""Networks and target-network updates shared by every agent.

Every network can be built for one seed (``stack_size=None``: plain ``nn.Linear`` layers
on ``(B, in)`` inputs) or for a stack of ``S`` independent seeds (``stack_size=S``: stacked
``(S, out, in)`` weights on ``(S, B, in)`` inputs, one ``baddbmm`` per layer). Slice ``i``
of a stacked layer has exactly the shape and meaning of the one-seed layer, so agent
code written with ``dim=-1`` reductions runs unchanged on both. The conv encoder
(:class:`ConvNet`, ``encoder=conv``) is one more layer in front of the same MLP head, its
stacked weights applied one seed at a time.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.optim import optimizer as _torch_optimizer

from offbench.agents.config import CONV_KERNEL

# Both dims of a stacked weight at least this: its gradient is computed directly in the
# weight's layout (see _WideLinear). Below it, MKL's small-matrix kernels sum in another
# order for the transposed product, so those layers keep autograd's baddbmm backward.
_DIRECT_GRAD_MIN = 64


class _WideLinear(torch.autograd.Function):
    """``baddbmm(bias, x, W^T)`` whose weight gradient arrives in W's own layout.

    autograd's baddbmm backward computes ``x^T @ grad``, an ``(S, in, out)`` tensor that
    is W's gradient transposed, and accumulating it into the ``(S, out, in)`` weight costs
    a strided copy of the whole weight every step. ``grad^T @ x`` is that gradient
    computed as ``(S, out, in)`` (what ``nn.Linear``'s backward does for one seed); for
    layers of at least ``_DIRECT_GRAD_MIN`` in both dims it gives the same bits. The
    input and bias gradients are autograd's own calls.
    """

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
        ctx.save_for_backward(x, weight)
        return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))

    @staticmethod
    def backward(ctx, grad: Tensor):
        x, weight = ctx.saved_tensors
        need_x, need_w, need_b = ctx.needs_input_grad
        return (torch.bmm(grad, weight) if need_x else None,
                torch.bmm(grad.transpose(1, 2), x) if need_w else None,
                grad.sum(1) if need_b else None)


class StackedLinear(nn.Module):
    """S independent ``nn.Linear`` layers applied as one batched matmul."""

    def __init__(self, stack_size: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(stack_size, out_dim, in_dim))
        self.bias = nn.Parameter(torch.empty(stack_size, out_dim))
        bound = 1.0 / math.sqrt(in_dim) if in_dim > 0 else 0.0
        # nn.Linear's default init per slice (callers that need seed-exact init load it).
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)
        self._direct_grad = min(in_dim, out_dim) >= _DIRECT_GRAD_MIN

    def forward(self, x: Tensor) -> Tensor:
        """(S, B, in) -> (S, B, out)."""
        if self.weight.shape[1] == 1:
            # bmm with one output column takes another CPU kernel for S=1 than for S>1,
            # so a V head would depend on its stack size; nn.Linear's addmm per seed does not.
            # unbind, not x[i]: its backward stacks the seeds' gradients once, where x[i]'s
            # adds S zero-filled copies of the whole input (the same values).
            return torch.stack([torch.addmm(b, xi, w.T) for b, xi, w in
                                zip(self.bias.unbind(0), x.unbind(0), self.weight.unbind(0),
                                    strict=True)])
        if self._direct_grad and torch.is_grad_enabled() and self.weight.requires_grad:
            return _WideLinear.apply(x, self.weight, self.bias)
        return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight.transpose(1, 2))


class MLP(nn.Sequential):
    """A ReLU MLP: the modules (and ``state_dict`` keys) of the equivalent ``nn.Sequential``.

    ``forward`` calls each layer's kernel directly and applies ReLU in place, skipping
    the per-module ``__call__`` machinery (module hooks are not run): at 2x256 on one
    CPU thread that dispatch is a measurable part of an update. In-place is safe
    because neither matmul's backward reads its own output.
    """

    def __init__(self, *layers: nn.Module) -> None:
        super().__init__(*layers)
        self._linears = [m for m in layers if not isinstance(m, nn.ReLU)]

    def forward(self, x: Tensor) -> Tensor:
        last = len(self._linears) - 1
        for i, layer in enumerate(self._linears):
            x = layer.forward(x)
            if i < last:
                x = x.relu_()
        return x


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int] = (256, 256),
        stack_size: int | None = None) -> MLP:
    """A ReLU MLP; ``hidden=()`` gives a single linear layer (the hand-computed tests use it).

    With ``stack_size=S`` it is S independent MLPs evaluated together on ``(S, B, in)``.
    """
    def linear(i: int, o: int) -> nn.Module:
        return nn.Linear(i, o) if stack_size is None else StackedLinear(stack_size, i, o)

    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [linear(last, int(width)), nn.ReLU()]
        last = int(width)
    layers.append(linear(last, out_dim))
    return MLP(*layers)


# MinAtar's reference network (Young & Tian 2019): one 3x3 convolution, 16 channels, stride 1.
CONV_CHANNELS = 16


def _conv_features(x: Tensor, weight: Tensor, bias: Tensor, shape: tuple[int, int, int]
                   ) -> Tensor:
    """One seed's conv layer: rows (N, H*W*C) or images (N, H, W, C), channels last as
    datasets store them -> ReLU features (N, 16 * (H-2) * (W-2)), flattened (c, y, x)."""
    h, w, c = shape
    images = x.reshape(x.shape[0], h, w, c).permute(0, 3, 1, 2)  # NCHW view, no copy
    return F.conv2d(images, weight, bias).relu_().flatten(1)


class StackedConv2d(nn.Module):
    """The weights of S independent ``nn.Conv2d(in, out, k)`` layers (stride 1, no
    padding): slice i is seed i's layer, in its shape and meaning.

    :class:`ConvNet` applies them as one ``F.conv2d`` per seed on that seed's own
    ``(N, C, H, W)`` images: the kernel, shapes and summation order of the one-seed
    layer, so its bits. A grouped convolution over all seeds (groups=S) gives other bits
    and is not faster here (docs/agents.md, the conv encoder).
    """

    def __init__(self, stack_size: int, in_channels: int, out_channels: int,
                 kernel: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(stack_size, out_channels, in_channels, kernel,
                                               kernel))
        self.bias = nn.Parameter(torch.empty(stack_size, out_channels))
        # nn.Conv2d's default init (kaiming_uniform with a=sqrt(5) is this bound) per slice;
        # callers that need seed-exact init load it, as for StackedLinear.
        bound = 1.0 / math.sqrt(in_channels * kernel * kernel)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)


class ConvNet(nn.Module):
    """The conv encoder, then the MLP head: ``conv`` (3x3, 16 channels, ReLU, flattened)
    and ``head`` (:func:`mlp` on its features), for one seed or a stack of S.

    Takes what an agent passes any network on s: flat rows ``(N, H*W*C)`` (or ``(S, N,
    H*W*C)`` stacked), or the images themselves, channels last; values as they are
    (float32 0/1 for MinAtar's uint8 planes). The NCHW view is made inside the net.
    """

    def __init__(self, obs_shape: Sequence[int], out_dim: int, hidden: Sequence[int],
                 stack_size: int | None = None) -> None:
        super().__init__()
        h, w, c = (int(d) for d in obs_shape)
        self.obs_shape = (h, w, c)
        self.stack_size = stack_size
        self.conv = (nn.Conv2d(c, CONV_CHANNELS, CONV_KERNEL) if stack_size is None
                     else StackedConv2d(stack_size, c, CONV_CHANNELS, CONV_KERNEL))
        features = CONV_CHANNELS * (h - CONV_KERNEL + 1) * (w - CONV_KERNEL + 1)
        self.head = mlp(features, out_dim, hidden, stack_size)

    def forward(self, x: Tensor) -> Tensor:
        weight, bias = self.conv.weight, self.conv.bias
        if self.stack_size is None:
            return self.head(_conv_features(x, weight, bias, self.obs_shape))
        # Per seed (see StackedConv2d); unbind, not x[i], for one backward copy of the grads.
        z = torch.stack([_conv_features(xi, wi, bi, self.obs_shape) for xi, wi, bi in
                         zip(x.unbind(0), weight.unbind(0), bias.unbind(0), strict=True)])
        return self.head(z)


def encoder_net(encoder: str, obs_shape: Sequence[int] | None, obs_dim: int, out_dim: int,
                hidden: Sequence[int], stack_size: int | None = None) -> nn.Module:
    """A network on observations with the config's ``encoder``: ``mlp`` on the flat
    ``obs_dim`` inputs, or ``conv`` (:class:`ConvNet`) on images of ``obs_shape``."""
    if encoder == "conv":
        return ConvNet(obs_shape, out_dim, hidden, stack_size)
    return mlp(obs_dim, out_dim, hidden, stack_size)


def frozen_copy(net: nn.Module) -> nn.Module:
    """A copy that never receives gradients: the target network Q_hat."""
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


# Per-seed tensors whose size is a multiple of this are split at vector-lane boundaries
# by any CPU (AVX-512 is 16 floats; 64 leaves room for unrolled loops).
_LANES = 64


class FusedAdam(torch.optim.Adam):
    """torch's fused Adam, calling its kernel directly once every moment exists.

    ``Optimizer.step``'s wrapper (profiling record, hooks) and ``Adam.step``'s checks
    (grad-scaler, capturable, devices, regrouping) cost more than the fused kernel itself
    at 2x256 on CPU. This runs the same kernel on the same state tensors, so results and
    ``state_dict`` are Adam's bit for bit. Anything unusual (a closure, several groups,
    amsgrad, weight decay, a tensor lr, step hooks, a missing grad or moment) goes
    through ``Adam.step`` unchanged.

    With ``stack_size=S`` (weights stacked over S seeds) each seed must get the maths it
    would get alone. The fused kernel runs vector code over whole vector lanes and scalar
    code over the tail, so a small per-seed tensor (a 2-action bias) would be split across
    lanes differently for each S: a per-seed tensor whose size is not a multiple of
    ``_LANES`` goes to the kernel as one slice per seed.
    """

    def __init__(self, params, stack_size: int | None = None, **kwargs) -> None:
        super().__init__(params, **kwargs)
        self._stack = stack_size
        # (param, seed index or None) per kernel entry, the moments and steps per entry,
        # and each param's step once (for the increment).
        self._lists: tuple[list, ...] | None = None
        # An instance attribute shadows the class's hooked ``step``: the fast path skips
        # the wrapper, and falls back to it (``type(self).step``) whenever it is needed.
        self.step = self._step

    def _plain(self) -> bool:
        group = self.param_groups[0]
        return (len(self.param_groups) == 1 and group["fused"] and not group["amsgrad"]
                and not group["maximize"] and group["weight_decay"] == 0
                and not torch.is_tensor(group["lr"]) and not self._optimizer_step_pre_hooks
                and not self._optimizer_step_post_hooks and not _GLOBAL_HOOKS[0]
                and not _GLOBAL_HOOKS[1])

    def _slices(self, p: Tensor) -> list[int | None]:
        split = (self._stack is not None and p.dim() > 0 and p.shape[0] == self._stack
                 and p[0].numel() % _LANES != 0)
        return list(range(self._stack)) if split else [None]

    def _init_state(self) -> bool:
        """Adam's lazy moment init, done here for a stack so its first step is split too."""
        if self._stack is None:
            return False
        for p in self.param_groups[0]["params"]:
            if not self.state[p]:
                self.state[p].update(
                    step=torch.zeros((), dtype=torch.float32, device=p.device),
                    exp_avg=torch.zeros_like(p, memory_format=torch.preserve_format),
                    exp_avg_sq=torch.zeros_like(p, memory_format=torch.preserve_format))
        return True

    def _state_lists(self) -> tuple[list, ...] | None:
        if self._lists is None:
            params = self.param_groups[0]["params"]
            if not all(self.state.get(p) for p in params) and not self._init_state():
                return None  # before the first step: Adam.step creates the moments
            where, exp_avgs, exp_avg_sqs, steps = [], [], [], []
            for p in params:
                st = self.state[p]
                for i in self._slices(p):
                    where.append((p, i))
                    exp_avgs.append(st["exp_avg"] if i is None else st["exp_avg"][i])
                    exp_avg_sqs.append(st["exp_avg_sq"] if i is None else st["exp_avg_sq"][i])
                    steps.append(st["step"])
            self._lists = (where, exp_avgs, exp_avg_sqs, steps,
                           [self.state[p]["step"] for p in params])
        return self._lists

    def _step(self, closure=None):
        lists = self._state_lists() if closure is None and self._plain() else None
        missing = lists is not None and any(p.grad is None for p, _ in lists[0])
        if lists is None or (missing and self._stack is None):
            return type(self).step(self, closure)
        if missing:  # skip grad-less params, as Adam.step does, and keep the seeds split
            keep = [k for k, (p, _) in enumerate(lists[0]) if p.grad is not None]
            lists = (*[[lst[k] for k in keep] for lst in lists[:4]],
                     [st for p, st in zip(self.param_groups[0]["params"], lists[4],
                                          strict=True) if p.grad is not None])
        where, exp_avgs, exp_avg_sqs, steps, own_steps = lists
        params = [p if i is None else p[i] for p, i in where]
        grads = [p.grad if i is None else p.grad[i] for p, i in where]
        group = self.param_groups[0]
        beta1, beta2 = group["betas"]
        torch._foreach_add_(own_steps, 1)
        torch._fused_adam_(
            params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=group["lr"],
            beta1=beta1, beta2=beta2, weight_decay=0.0, eps=group["eps"], maximize=False,
            grad_scale=None, found_inf=None,
        )
        return None

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Drop every grad (what ``set_to_none=True`` does), without the profiling record."""
        if not set_to_none or len(self.param_groups) != 1:
            return super().zero_grad(set_to_none)
        for p in self.param_groups[0]["params"]:
            p.grad = None
        return None

    def load_state_dict(self, state_dict) -> None:
        super().load_state_dict(state_dict)
        self._lists = None  # loading replaces the moment tensors


# torch keeps the global optimizer hooks in these module dicts; a fast step honours them.
_GLOBAL_HOOKS = (getattr(_torch_optimizer, "_global_optimizer_pre_hooks", {}),
                 getattr(_torch_optimizer, "_global_optimizer_post_hooks", {}))


def adam(params, lr: float, stack_size: int | None = None) -> torch.optim.Adam:
    """Adam (Kingma & Ba, 2015); the fused kernel where torch has one (~25% faster on CPU).

    Adam is per element, so on stacked weights each seed keeps exactly its own moments;
    ``stack_size`` keeps its arithmetic exactly its own too (see :class:`FusedAdam`).
    """
    params = list(params)
    try:
        return FusedAdam(params, stack_size=stack_size, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


def _params(x: nn.Module | Sequence[Tensor]) -> list[Tensor]:
    return list(x.parameters()) if isinstance(x, nn.Module) else list(x)


@torch.no_grad()
def polyak_update(target: nn.Module | Sequence[Tensor], source: nn.Module | Sequence[Tensor],
                  tau: float) -> None:
    """target <- (1 - tau) target + tau source, in place (Lillicrap et al., 2016).

    Takes modules or their parameter lists (callers on the hot path keep the lists).
    """
    torch._foreach_lerp_(_params(target), _params(source), tau)


@torch.no_grad()
def hard_update(target: nn.Module | Sequence[Tensor], source: nn.Module | Sequence[Tensor]
                ) -> None:
    """target <- source (Mnih et al., 2015)."""
    torch._foreach_copy_(_params(target), _params(source))
