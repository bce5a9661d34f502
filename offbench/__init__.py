"""offbench: a D4RL-style benchmark and dataset registry for discrete-action offline RL."""

from __future__ import annotations

import offbench.envs  # noqa: F401  (registers offbench/GridWorld-4x8-v0 with Gymnasium)
from offbench._version import __version__
from offbench.data import Dataset, load_dataset

__all__ = ["Dataset", "load_dataset", "__version__"]
