"""offbench's own Gymnasium environments; importing this module registers them."""

from __future__ import annotations

import gymnasium

from offbench.envs.gridworld import DEFAULT_LAYOUT, GridWorldEnv

GRIDWORLD_ID = "offbench/GridWorld-4x8-v0"

# Re-importing (e.g. after importlib.reload) must not re-register: Gymnasium warns on that.
if GRIDWORLD_ID not in gymnasium.registry:
    gymnasium.register(
        id=GRIDWORLD_ID,
        entry_point="offbench.envs.gridworld:GridWorldEnv",
        max_episode_steps=100,
    )

__all__ = ["DEFAULT_LAYOUT", "GRIDWORLD_ID", "GridWorldEnv"]
