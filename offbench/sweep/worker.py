"""What a sweep worker process sets up once, whatever the backend (local, Ray actor).

Imported by the local backend's fork server (so forked workers inherit torch and the
training code already imported) and called once per worker: one torch thread (a worker
is one core), the spared ``torch._dynamo`` import, death with the parent, and the
per-process dataset cache.
"""

from __future__ import annotations

import ctypes
import os
import signal

import torch

import offbench.train.loop  # noqa: F401 - imported once here, inherited by forked workers
import offbench.train.seeds  # noqa: F401
from offbench.sweep.cells import cache_datasets, clear_stale_scratch
from offbench.train.loop import skip_dynamo_import

_PR_SET_PDEATHSIG = 1
# The driver's settings a cell must see (store, remote, test hooks): a worker forked from
# the fork server, or a Ray actor, has the environment of its own start, so each task
# brings them.
_ENV_PREFIXES = ("OFFBENCH_", "MINARI_")


def task_env() -> dict[str, str]:
    """The driver's settings to send with a task."""
    return {k: v for k, v in os.environ.items() if k.startswith(_ENV_PREFIXES)}


def apply_env(env: dict[str, str]) -> None:
    """In the worker: the driver's settings for this task, and none left over from an
    earlier one."""
    for name in [n for n in os.environ if n.startswith(_ENV_PREFIXES) and n not in env]:
        del os.environ[name]
    os.environ.update(env)


def setup() -> None:
    torch.set_num_threads(1)
    skip_dynamo_import()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to answer
    _die_with_parent()
    cache_datasets()
    clear_stale_scratch()  # in /dev/shm and the temp folder: either may hold a dead one's


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the closed pipe to the driver still ends the worker
