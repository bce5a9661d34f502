"""Training and evaluation: the shared loop, the run protocol and seeds (run folders:
:mod:`offbench.runs`).

The package imports eagerly, torch with it; the CLI's ``--help`` stays fast because the
CLI's entry module loads a command's module only when that command runs.
"""

from __future__ import annotations

from offbench.errors import InvalidInputError
from offbench.runs import MAX_SEEDS
from offbench.train.ensure import ensure_runs, options_for
from offbench.train.loop import train, train_stacked
from offbench.train.protocol import RunProtocol, check_seed_count
from offbench.train.request import TrainRequest
from offbench.train.seeds import run_seeds

# The embedded default dataset of `offbench eval` (a small standard CartPole dataset
# bundled with the repo); the one place that names it.
DEFAULT_DATASET = "offbench/cartpole/dqlrnd-v0"
# The one default runs folder: every command that writes or reads runs uses it unless
# told otherwise (the committed leaderboards/ is only ever named explicitly).
DEFAULT_RUNS = "runs"

__all__ = ["DEFAULT_DATASET", "DEFAULT_RUNS", "RunProtocol", "TrainRequest", "ensure_runs",
           "options_for", "parse_seeds", "run_seeds", "train", "train_stacked"]


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,5' and '1-3,7' work too; order kept, duplicates dropped.

    More than ``MAX_SEEDS`` seeds is refused before a range is expanded.
    """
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

