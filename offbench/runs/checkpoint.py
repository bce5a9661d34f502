"""A run's checkpoint: the one format, written atomically, read as tensors only."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from offbench.fs import atomic_write
from offbench.runs.files import damaged


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` through the atomic writer: a kill never leaves a torn checkpoint.

    Serialized in memory first: torch's writer turns a full disk into a RuntimeError
    ("unexpected pos"), while the plain write gives the OSError (ENOSPC) it is."""
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read and check a checkpoint onto the CPU; weights only, so it cannot run code."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user problem
        raise damaged(path, f"cannot be read as a weights-only checkpoint: "
                                 f"{type(exc).__name__}") from None
    kinds = {"algo": str, "config": dict, "agent": dict, "generator": torch.Tensor,
             "torch_rng": torch.Tensor, "train_time_s": (int, float),
             "eval_time_s": (int, float)}
    bad = [k for k, t in kinds.items() if not isinstance(ckpt.get(k) if isinstance(ckpt, dict)
                                                          else None, t)]
    if not isinstance(ckpt, dict) or type(ckpt.get("update")) is not int or ckpt["update"] < 0:
        bad.insert(0, "update")
    if bad:
        raise damaged(path, f"missing or wrong '{bad[0]}'")
    return ckpt
