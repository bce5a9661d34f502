"""What every worker process does first, whatever starts it (a local process, an actor).

One thread for the numerical libraries (a worker is one core: the workers are the
parallelism), Ctrl-C left to the parent (it reaches the whole process group; the parent
stops the workers), and death with the parent: PR_SET_PDEATHSIG on Linux (the process
that forked it), a watchdog thread on the parent's sentinel (the process that asked for
it: under forkserver the fork server is the one that forked, and it outlives a killed
parent while its workers live), and :func:`exit_if_orphaned` for a task's own checks.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading

_PR_SET_PDEATHSIG = 1
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
_PARENT: int | None = None


def limit_threads(threads: int) -> None:
    """``threads`` threads for OpenMP/BLAS and, when it is loaded, torch (not imported
    here: the layer knows no library; a forked worker inherits a loaded one)."""
    for name in _THREAD_VARIABLES:
        os.environ[name] = str(threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)


def start_worker(creator: int, forked: bool, threads: int | None = 1) -> None:
    """In a new worker: tie it to its parent and limit its threads. ``creator``: the
    pid that asked for it; ``forked``: it is the parent (not a fork server)."""
    global _PARENT
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    _PARENT = os.getppid()
    if forked and _PARENT != creator:  # the parent died before prctl took effect
        os._exit(1)
    _watch_parent()
    if threads:
        limit_threads(threads)


def parent_pid() -> int | None:
    """The pid this worker dies with (None outside a worker)."""
    return _PARENT


def exit_if_orphaned() -> None:
    """Leave at once when the parent has died (a task's own check while it waits)."""
    if _PARENT is not None and os.getppid() != _PARENT:
        os._exit(1)


def _watch_parent() -> None:
    """Leave when the process that started this one dies, even mid-task (a task may
    not report for minutes)."""
    parent = multiprocessing.parent_process()
    if parent is None:  # not a multiprocessing child (a Ray actor): PDEATHSIG remains
        return

    def watch() -> None:
        parent.join()  # its sentinel closes when it dies
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="offbench-parent-watch").start()


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the closed pipe to the parent and exit_if_orphaned remain
