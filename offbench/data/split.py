"""A deterministic, episode-level validation split of a dataset.

Model selection needs transitions the policy was not trained on, and transitions of one
episode are correlated, so whole episodes are held out. Episode ``i`` is held out when

    sha256(f"{dataset sha256}:{i}:{split seed}") read as a number in [0, 1) < fraction

so the split depends only on the dataset's content, the episode index and the split seed:
the same on every machine and in every version, independent of numpy's RNG, and a change
of one episode's data changes the dataset's hash and with it the whole split (a new
dataset gets a new split). The held-out share is ``fraction`` in expectation, not exactly;
at least one episode is held out and one kept whenever the dataset has two or more.

Not wired into training yet: runs still train on all the data (the run protocol does not
name a split).
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np

from offbench.errors import InvalidInputError

DEFAULT_FRACTION = 0.1


class Split(NamedTuple):
    train: np.ndarray  # transition indices, ascending
    heldout: np.ndarray  # transition indices, ascending
    heldout_episodes: np.ndarray  # episode indices, ascending


def _uniform(key: str) -> float:
    """sha256 of ``key`` as a number in [0, 1) (its first 8 bytes)."""
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "big") / 2.0**64


def heldout_episodes(sha256: str, num_episodes: int, fraction: float = DEFAULT_FRACTION,
                     seed: int = 0) -> np.ndarray:
    """Indices of the held-out episodes (bool mask of length ``num_episodes``)."""
    if not 0.0 < fraction < 1.0:
        raise InvalidInputError(f"split fraction {fraction} must be in (0, 1)")
    if not sha256:
        raise InvalidInputError("the dataset has no sha256: a split needs its content hash")
    draws = np.array([_uniform(f"{sha256}:{i}:{seed}") for i in range(num_episodes)])
    held = draws < fraction
    if num_episodes >= 2 and not held.any():
        held[int(draws.argmin())] = True
    if num_episodes >= 2 and held.all():
        held[int(draws.argmax())] = False
    return held


def split_episodes(episode_starts: np.ndarray, num_transitions: int, sha256: str,
                   fraction: float = DEFAULT_FRACTION, seed: int = 0) -> Split:
    """Train and held-out transition indices for episodes starting at ``episode_starts``."""
    starts = np.asarray(episode_starts, dtype=np.int64)
    held = heldout_episodes(sha256, len(starts), fraction, seed)
    lengths = np.diff(np.append(starts, num_transitions))
    per_transition = np.repeat(held, lengths)
    idx = np.arange(num_transitions)
    return Split(idx[~per_transition], idx[per_transition], np.flatnonzero(held))


def validation_split(dataset, fraction: float = DEFAULT_FRACTION, seed: int = 0) -> Split:
    """:func:`split_episodes` of a :class:`~offbench.data.dataset.Dataset`."""
    return split_episodes(dataset.episode_starts, len(dataset), dataset.sha256, fraction, seed)
