"""Numeric precision of training: float32, or bfloat16 mixed precision on the CPU.

``bf16`` runs each update (and pre-training) under ``torch.autocast``: matrix products
and their gradients in bfloat16, weights, optimizer moments, losses and evaluation in
float32. A 2x256 MLP update is dominated by its matrix products, which CPUs with
AVX512-BF16 or AMX run about twice as fast in bfloat16. Precision is part of the run
protocol: runs of different precisions are never compared as like for like.
"""

from __future__ import annotations

import contextlib
import os

import torch

from offbench.errors import InvalidInputError

PRECISIONS = ("fp32", "bf16")
DEFAULT = "fp32"


def check_precision(precision: str) -> str:
    """The precision name, or one line naming the choices."""
    if precision not in PRECISIONS:
        raise InvalidInputError(
            f"--precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    return precision


def cpu_has_bf16() -> bool:
    """Whether this CPU runs bfloat16 matrix products natively (AVX512-BF16 or AMX).

    ``OFFBENCH_NO_BF16=1`` answers no, to try the refusal on a CPU that has it.
    """
    if os.environ.get("OFFBENCH_NO_BF16") == "1":
        return False
    cpu = getattr(torch, "cpu", None)
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(cpu, name, lambda: False)()) for name in checks)


def check_supported(precision: str, device: str = "cpu") -> None:
    """Refuse bf16 on a CPU without native bfloat16, where it would only be slower."""
    check_precision(precision)
    if precision == "bf16" and str(device).startswith("cpu") and not cpu_has_bf16():
        raise InvalidInputError(
            "--precision bf16: this CPU has no native bfloat16 (AVX512-BF16 or AMX), so "
            "bf16 would be slower than fp32 here; use --precision fp32")


def autocast(precision: str, device: str = "cpu"):
    """The context one training step runs in."""
    if precision == "fp32":
        return contextlib.nullcontext()
    kind = "cuda" if str(device).startswith("cuda") else "cpu"
    return torch.autocast(kind, dtype=torch.bfloat16)
