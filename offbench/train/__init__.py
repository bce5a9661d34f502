"""Training and evaluation: the shared loop, the run protocol and seeds (run folders:
:mod:`offbench.runs`).

Torch-using modules load on first use, so the CLI's ``--help`` stays fast.
"""

from __future__ import annotations

# The embedded default dataset of `offbench eval` (a small standard CartPole dataset
# bundled with the repo); the one place that names it.
DEFAULT_DATASET = "offbench/cartpole/dqlrnd-v0"
# The one default runs folder: every command that writes or reads runs uses it unless
# told otherwise (the committed leaderboards/ is only ever named explicitly).
DEFAULT_RUNS = "runs"

__all__ = ["DEFAULT_DATASET", "DEFAULT_RUNS", "RunProtocol", "ensure_runs", "options_for", "parse_seeds",
           "run_seeds", "train", "train_stacked"]

_LAZY = {"train": "loop", "train_stacked": "loop", "run_seeds": "seeds",
         "RunProtocol": "protocol", "ensure_runs": "ensure", "options_for": "ensure"}


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,5' and '1-3,7' work too; order kept, duplicates dropped.

    More than ``MAX_SEEDS`` seeds is refused before a range is expanded.
    """
    from offbench.errors import InvalidInputError
    from offbench.runs import MAX_SEEDS
    from offbench.train.protocol import check_seed_count

    ranges = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            first, last = int(lo), int(hi) if sep else int(lo)
            if first < 0 or last < first:
                raise ValueError
            ranges.append((first, last))
    except ValueError:
        raise InvalidInputError(
            f"--seeds {text!r}: use a range like 0-4, a list like 0,2,5, or both (1-3,7)"
        ) from None
    check_seed_count(range(sum(min(b - a + 1, MAX_SEEDS + 1) for a, b in ranges)))
    seeds = list(dict.fromkeys(s for a, b in ranges for s in range(a, b + 1)))
    check_seed_count(seeds)
    return seeds


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"offbench.train.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'offbench.train' has no attribute {name!r}")
