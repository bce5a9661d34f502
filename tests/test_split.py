"""The episode-level validation split: deterministic, disjoint, covering, whole episodes."""

from __future__ import annotations

import numpy as np
import pytest

from offbench.data.split import heldout_episodes, split_episodes
from offbench.errors import InvalidInputError

SHA = "ab" * 32


def _starts(lengths):
    return np.concatenate([[0], np.cumsum(lengths)[:-1]]), int(np.sum(lengths))


def test_split_is_deterministic_disjoint_and_covers():
    rng = np.random.default_rng(0)
    starts, n = _starts(rng.integers(1, 30, size=200))
    a = split_episodes(starts, n, SHA, 0.2, seed=3)
    b = split_episodes(starts, n, SHA, 0.2, seed=3)
    assert np.array_equal(a.heldout, b.heldout) and np.array_equal(a.train, b.train)
    assert not set(a.train) & set(a.heldout)
    assert np.array_equal(np.sort(np.concatenate([a.train, a.heldout])), np.arange(n))
    # about the fraction asked for (200 episodes: 0.2 +- 4 standard deviations)
    assert 0.2 - 4 * (0.2 * 0.8 / 200) ** 0.5 < len(a.heldout_episodes) / 200 < 0.2 + 0.12


def test_split_holds_out_whole_episodes():
    starts, n = _starts([5, 3, 7, 2, 9, 4, 6, 1] * 10)
    split = split_episodes(starts, n, SHA, 0.3)
    ends = np.append(starts[1:], n)
    held = set(split.heldout.tolist())
    for e, (lo, hi) in enumerate(zip(starts, ends, strict=True)):
        inside = {t in held for t in range(lo, hi)}
        assert inside == {e in set(split.heldout_episodes.tolist())}


def test_split_depends_on_seed_and_dataset_hash():
    base = heldout_episodes(SHA, 500, 0.5, seed=0)
    assert not np.array_equal(base, heldout_episodes(SHA, 500, 0.5, seed=1))
    assert not np.array_equal(base, heldout_episodes("cd" * 32, 500, 0.5, seed=0))
    # adding episodes keeps the earlier episodes' assignment (a hash per index)
    assert np.array_equal(base[:100], heldout_episodes(SHA, 100, 0.5, seed=0))


def test_split_keeps_one_of_each_side_and_refuses_bad_input():
    held = heldout_episodes(SHA, 2, 0.001)
    assert held.sum() == 1
    held = heldout_episodes(SHA, 3, 0.999)
    assert held.sum() == 2
    with pytest.raises(InvalidInputError, match="fraction"):
        heldout_episodes(SHA, 10, 1.0)
    with pytest.raises(InvalidInputError, match="sha256"):
        heldout_episodes(None, 10, 0.1)
