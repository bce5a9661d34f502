"""What a sweep worker process sets up once, whatever the backend (local, Ray actor).

Imported by the local backend's fork server (so forked workers inherit torch and the
training code already imported) and called once per worker: one torch thread (a worker
is one core), the spared ``torch._dynamo`` import, death with the parent, and the
per-process dataset cache.
"""

from __future__ import annotations

import signal

import torch

import offbench.train.loop  # noqa: F401 - imported once here, inherited by forked workers
import offbench.train.seeds  # noqa: F401

_PR_SET_PDEATHSIG = 1


def setup() -> None:
    from offbench.sweep.cells import cache_datasets
    from offbench.train.loop import skip_dynamo_import

    torch.set_num_threads(1)
    skip_dynamo_import()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to answer
    _die_with_parent()
    cache_datasets()


def _die_with_parent() -> None:
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the closed pipe to the driver still ends the worker
