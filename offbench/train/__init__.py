"""Training and evaluation: the shared loop, greedy evaluation, run directories.

Torch-using modules load on first use, so the CLI's ``--help`` stays fast.
"""

from __future__ import annotations

# The embedded default dataset of `offbench eval` (a small standard CartPole dataset
# bundled with the repo); the one place that names it.
DEFAULT_DATASET = "offbench/cartpole/dqlrnd-v0"

__all__ = ["DEFAULT_DATASET", "parse_seeds", "run_path", "run_seeds", "train", "train_stacked"]


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,5' and '1-3,7' work too; order kept, duplicates dropped."""
    from offbench.errors import OffbenchError

    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            first, last = int(lo), int(hi) if sep else int(lo)
            if first < 0 or last < first:
                raise ValueError
            seeds += [s for s in range(first, last + 1) if s not in seeds]
    except ValueError:
        raise OffbenchError(
            f"--seeds {text!r}: use a range like 0-4, a list like 0,2,5, or both (1-3,7)"
        ) from None
    return seeds


def __getattr__(name: str):
    if name in ("train", "run_seeds", "train_stacked"):
        from offbench.train import loop

        return getattr(loop, name)
    if name == "run_path":
        from offbench.train.runs import run_path

        return run_path
    raise AttributeError(f"module 'offbench.train' has no attribute {name!r}")
