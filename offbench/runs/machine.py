"""The machine a run trained on: its CPU model and the vector extensions torch's kernels
may use. Recorded in every run's config (where it started) and summary (where it ended),
because a seed's numbers are byte-identical on one machine, not across CPUs: an AVX2 CPU
and an AVX-512 one sum floats in other orders, so a retrained run may differ in its last
digits and, after 10,000 updates, in its scores.

A build of torch without ``get_cpu_capability`` records none.
"""

from __future__ import annotations

import functools
import platform
from pathlib import Path
from typing import Any

import torch

CPUINFO = Path("/proc/cpuinfo")
# The extensions that change which kernels run: AVX2, AVX-512 (and its bf16 instructions,
# which the bf16 precision uses) and AMX tiles. Other flags do not change a result.
VECTOR_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8")


def parse_cpuinfo(text: str) -> tuple[str | None, list[str] | None]:
    """(model name, the :data:`VECTOR_FLAGS` it has) from ``/proc/cpuinfo``'s text, its
    first processor's block; None where the text does not say (an ARM CPU has no
    ``flags`` line: its vector extensions are none of these)."""
    model = flags = None
    for line in text.splitlines():
        if not line.strip():
            if model is not None or flags is not None:
                break  # the first processor's block is enough: all cores are alike
            continue
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if key in ("model name", "hardware") and model is None:
            model = value.strip() or None
        elif key in ("flags", "features") and flags is None:
            have = set(value.split())
            flags = [f for f in VECTOR_FLAGS if f in have]
    return model, flags


def _torch_capability() -> str | None:
    probe = getattr(getattr(torch.backends, "cpu", None), "get_cpu_capability", None)
    return str(probe()) if callable(probe) else None


def machine() -> dict[str, Any]:
    """``{"cpu", "cpu_flags", "arch", "torch_cpu_capability"}`` of this machine (None
    for what it does not say: no ``/proc/cpuinfo`` outside Linux); a fresh copy."""
    found = _machine()
    return {**found, "cpu_flags": None if found["cpu_flags"] is None
            else list(found["cpu_flags"])}


@functools.lru_cache(maxsize=1)
def _machine() -> dict[str, Any]:
    try:
        model, flags = parse_cpuinfo(CPUINFO.read_text(errors="replace"))
    except OSError:
        model, flags = None, None
    return {"cpu": model or platform.processor() or None, "cpu_flags": flags,
            "arch": platform.machine() or None, "torch_cpu_capability": _torch_capability()}
