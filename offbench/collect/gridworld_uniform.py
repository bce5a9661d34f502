"""The ``gridworld-uniform`` collect policy: the grid world dataset of the DIQL paper (Fig. 8).

A fixed random subset of the valid (state, action) pairs (``coverage`` of them, chosen with the
seed) is sampled uniformly, each draw taken straight from the env's exact transition table.
The pairs left out are the out-of-distribution ones the Q-error table reports separately.

Each sample is its own one-step episode: ``terminated`` if the step enters the goal, else
``truncated``. The samples are not trajectories (the next sample does not start where the
last one ended), and a truncation is exactly the right flag for "the MDP goes on but this
record stops": Q-learning bootstraps through it. Which pairs are in the dataset is derivable
from the data (``obs_to_state(observations)``, ``actions``) and also listed in the recipe.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from offbench.collect.options import PolicyOptions, require_range, takes
from offbench.collect.recorder import EpisodeRecorder
from offbench.errors import InvalidInputError


@dataclass
class GridworldOptions(PolicyOptions):
    coverage: float = 0.65  # share of the valid (state, action) pairs in the dataset

    def __post_init__(self) -> None:
        require_range("coverage", self.coverage, 0.0, 1.0, open_low=True)


@takes(GridworldOptions)
def collect_gridworld_uniform(
    env: gym.Env,
    steps: int,
    seed: int,
    recorder: EpisodeRecorder,
    on_episode: Callable[[float], None],
    opts: GridworldOptions,
) -> dict:
    """Record ``steps`` one-step samples drawn uniformly from a seeded subset of pairs."""
    grid = env.unwrapped
    if not hasattr(grid, "transition_table"):
        raise InvalidInputError(
            f"policy gridworld-uniform needs a grid world env with a transition table, "
            f"not {env.spec.id if env.spec else env}; use --env offbench/GridWorld-4x8-v0"
        )
    coverage = opts.coverage
    next_state, reward, terminal = grid.transition_table()
    rng = np.random.default_rng(seed)
    states = grid.decision_states()
    pairs = np.array([(s, a) for s in states for a in range(grid.action_space.n)])
    keep = max(1, round(coverage * len(pairs)))
    # The pairs that enter the goal always stay in: without one of them the data holds no
    # termination, no Q-learner can tell the goal from a wall, and the benchmark degenerates.
    enters_goal = terminal[next_state[pairs[:, 0], pairs[:, 1]]]
    others = np.flatnonzero(~enters_goal)
    chosen = np.concatenate(
        [np.flatnonzero(enters_goal), rng.permutation(others)[: max(0, keep - enters_goal.sum())]]
    )
    subset = pairs[np.sort(chosen)]
    keep = len(subset)
    # Every chosen pair appears at least once (a shuffled first pass), then uniform draws.
    first = rng.permutation(keep)[:steps]
    rest = rng.integers(0, keep, size=max(0, steps - keep))
    for i in np.concatenate([first, rest]):
        s, a = (int(x) for x in subset[i])
        s2 = int(next_state[s, a])
        term = bool(terminal[s2])
        recorder.reset(grid.state_to_obs(s))
        recorder.step(a, float(reward[s, a]), grid.state_to_obs(s2), term, not term)
        on_episode(float(reward[s, a]))
    return {
        "algorithm_name": "gridworld-uniform",
        "coverage": coverage,
        "pairs_in_dataset": int(keep),
        "valid_pairs": int(len(pairs)),
        "pairs": subset.tolist(),
    }
