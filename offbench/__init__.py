"""offbench: a D4RL-style benchmark and dataset registry for discrete-action offline RL."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("offbench")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+src"

import offbench.envs  # noqa: F401,E402  (registers offbench/GridWorld-4x8-v0 with Gymnasium)
from offbench.data import Dataset, load_dataset  # noqa: E402

__all__ = ["Dataset", "load_dataset", "__version__"]
