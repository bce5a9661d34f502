"""Simple behaviour policies for ``offbench collect``."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym

from offbench.collect.options import NoOptions, takes
from offbench.collect.recorder import EpisodeRecorder


@takes(NoOptions)
def random_policy(
    env: gym.Env,
    steps: int,
    seed: int,
    recorder: EpisodeRecorder,
    on_episode: Callable[[float], None],
    opts: NoOptions,
) -> dict:
    """Uniform random actions; the D4RL-style ``random`` quality level."""
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    recorder.reset(obs)
    ret = 0.0
    for _ in range(steps):
        action = env.action_space.sample()
        nxt, reward, terminated, truncated, _ = env.step(action)
        recorder.step(action, reward, nxt, terminated, truncated)
        ret += float(reward)
        if terminated or truncated:
            on_episode(ret)
            ret = 0.0
            obs, _ = env.reset()
            recorder.reset(obs)
    return {"algorithm_name": "random"}
