"""offbench: a D4RL-style benchmark and dataset registry for discrete-action offline RL.

The Python API mirrors the CLI: ``load_dataset``, ``fit`` (``offbench eval``),
``load_agent`` and ``evaluate`` (:mod:`offbench.api`, loaded on first use, so
``import offbench`` imports no torch).
"""

from __future__ import annotations

import offbench.envs  # noqa: F401  (registers offbench/GridWorld-4x8-v0 with Gymnasium)
from offbench._version import __version__
from offbench.data import Dataset, load_dataset

__all__ = ["Dataset", "FitResult", "evaluate", "fit", "load_agent", "load_dataset",
           "__version__"]

_API = ("FitResult", "evaluate", "fit", "load_agent")


def __getattr__(name: str):
    if name in _API:
        from offbench import api  # lazy: api imports torch; `import offbench` must not

        return getattr(api, name)
    raise AttributeError(f"module 'offbench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
