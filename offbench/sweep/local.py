"""The sweep's local backend: the engine's worker processes, one per core.

Workers are forked from a fork server that imported torch and the training code once
(:mod:`offbench.sweep.worker`), so a worker starts in a fraction of a second, even as a
replacement while the driver's live view runs a thread, and each keeps its loaded
datasets across cells. A worker that dies mid-cell fails its cell (the driver retries
it) and is replaced.
"""

from __future__ import annotations

from offbench.engine import LocalBackend as _EngineLocal
from offbench.sweep.worker import setup
from offbench.train.seeds import available_cores


def LocalBackend(workers: int | None = None) -> _EngineLocal:  # noqa: N802 - a backend class to callers
    """``workers`` processes (default: the cores this process may use)."""
    return _EngineLocal(workers or available_cores(), "forkserver", init=setup,
                        preload=("offbench.sweep.worker",), noun="cell",
                        startup_error="sweep workers die at start-up ({how}); run one cell "
                                      "with `offbench eval` to see why")


__all__ = ["LocalBackend"]
