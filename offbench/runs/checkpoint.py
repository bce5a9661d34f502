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


# The final networks of a packed run (files.WEIGHTS): what acting and offline evaluation
# read, without the optimizer moments and frozen target copies only training needs.
WEIGHTS_KIND = "offbench-weights/1"
TARGET_SUFFIX = "_target"  # QAgent's q_target: a lagged copy of q, used by its update only


def _is_optimizer(state: Any) -> bool:
    return isinstance(state, dict) and set(state) == {"state", "param_groups"}


def final_weights(ckpt: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's agent state less its optimizers' states and ``<net>_target`` copies
    of a kept ``<net>``; every other network (an RND's fixed random target, a V, a
    policy) is kept as it is."""
    state = ckpt["agent"]
    kept = {k: v for k, v in state.items() if not _is_optimizer(v)}
    for name in [k for k in kept if k.endswith(TARGET_SUFFIX)]:
        if name.removesuffix(TARGET_SUFFIX) in kept:
            del kept[name]
    return {"kind": WEIGHTS_KIND, "algo": ckpt["algo"], "update": ckpt["update"],
            "agent": kept}


def final_weights_bytes(checkpoint: Path) -> bytes:
    """The weights file of the checkpoint at ``checkpoint``, serialized."""
    buf = io.BytesIO()
    torch.save(final_weights(load_checkpoint(checkpoint)), buf)
    return buf.getvalue()


def load_weights(data: bytes, path: Path) -> dict[str, Any]:
    """Read and check a weights file's bytes (found at ``path``); tensors only."""
    try:
        weights = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user problem
        raise damaged(path, f"cannot be read as a weights-only file: "
                            f"{type(exc).__name__}") from None
    kinds = {"kind": str, "algo": str, "agent": dict, "update": int}
    bad = [k for k, t in kinds.items() if not isinstance(
        weights.get(k) if isinstance(weights, dict) else None, t)]
    if bad or weights["kind"] != WEIGHTS_KIND:
        raise damaged(path, f"missing or wrong '{(bad or ['kind'])[0]}'")
    return weights


def restore_state(fresh: dict[str, Any], kept: dict[str, Any]) -> dict[str, Any]:
    """A full agent state from a freshly built agent's (``fresh``) and a weights file's
    ``kept`` networks: optimizers start anew, a dropped ``<net>_target`` is ``<net>``."""
    state = {**fresh, **kept}
    for name in fresh:
        base = name.removesuffix(TARGET_SUFFIX)
        if name.endswith(TARGET_SUFFIX) and name not in kept and base in kept:
            state[name] = kept[base]
    return state
