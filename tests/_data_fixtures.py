"""Hand-built episodes and small datasets for the data-layer tests."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from offbench.collect.recorder import EpisodeRecorder

OBS_SPACE = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
ACT_SPACE = gym.spaces.Discrete(3)


def hand_built_arrays() -> dict[str, np.ndarray]:
    """Three episodes: terminated after 3 steps, truncated after 2, one-step terminated."""
    rec = EpisodeRecorder()
    rec.reset([0.0, 0.0])
    rec.step(0, 1.0, [1.0, 0.0], False, False)
    rec.step(1, 1.0, [2.0, 0.0], False, False)
    rec.step(2, 5.0, [3.0, 0.0], True, False)
    rec.reset([0.0, 1.0])
    rec.step(1, -1.0, [0.0, 2.0], False, False)
    rec.step(1, -1.0, [0.0, 3.0], False, True)
    rec.reset([9.0, 9.0])
    rec.step(2, 7.0, [-9.0, -9.0], True, False)
    return rec.arrays()


def write_hand_built(dataset_id: str = "test/hand/built-v0", **meta) -> str:
    from offbench.data import store

    store.write_dataset(
        dataset_id,
        hand_built_arrays(),
        observation_space=OBS_SPACE,
        action_space=ACT_SPACE,
        metadata={"env_id": None, **meta},
    )
    return dataset_id


def collect_random(
    dataset_id: str = "test/cartpole/random-v0", steps: int = 600, seed: int = 0
) -> str:
    from offbench.collect import collect

    return collect("CartPole-v1", "random", steps, seed, dataset_id)
