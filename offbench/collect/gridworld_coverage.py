"""Coverage-controlled grid-world datasets: the ``gridworld-coverage`` and
``gridworld-noisy-expert`` collect policies.

``gridworld-coverage`` samples one-step transitions uniformly over a chosen set of
(state, action) pairs, like ``gridworld-uniform``, but chooses the set so that the data can
say something. With ``detour=true`` (the default) the set always holds a start-to-goal path
that is *longer* than the shortest one, while no shortest path lies wholly inside it: the
shortcut is out of the data, so an in-sample learner can reach the goal, and one that
trusts out-of-data actions may find (or invent) a better route. With ``coverage=1`` and
``detour=false`` every pair is in, the sanity check on which sound methods approach Q*.

How the detour set is chosen: start from every pair; while the shortest start-to-goal path
over the remaining pairs is as short as the true one, drop one pair of such a path (in a
seeded random order, never one whose loss cuts the goal off). Every dropped pair stays out;
the remaining pairs' shortest path is the guaranteed path; random other pairs fill up to
``coverage``. The pairs that enter the goal stay in when allowed (without a termination the
data cannot tell the goal from a wall).

``gridworld-noisy-expert`` records real episodes of an epsilon-greedy policy on exact Q*
until the step budget is spent: narrow data, where most actions are out of distribution.

Both record, in the recipe, the pairs, the support-optimal return and the guaranteed path,
so the exact references ship with the dataset (and can be recomputed from its data).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from offbench.collect.options import PolicyOptions, require_range, takes
from offbench.collect.recorder import EpisodeRecorder
from offbench.envs.support import references, support_from_data
from offbench.errors import InvalidInputError


@dataclass
class CoverageOptions(PolicyOptions):
    coverage: float = 0.6  # share of the valid (state, action) pairs in the dataset
    detour: bool = True  # keep a longer in-data start-to-goal path and the shortcut out

    def __post_init__(self) -> None:
        require_range("coverage", self.coverage, 0.0, 1.0, open_low=True)
        if self.detour and self.coverage >= 1.0:
            raise InvalidInputError(
                "option coverage=1 holds every pair, the shortest path included, so it cannot "
                "keep the shortcut out: pass --opt detour=false for full coverage"
            )


@dataclass
class NoisyExpertOptions(PolicyOptions):
    epsilon: float = 0.2  # chance of a uniform random action at each step

    def __post_init__(self) -> None:
        require_range("epsilon", self.epsilon, 0.0, 1.0)


def _grid(env: gym.Env, policy: str):
    grid = env.unwrapped
    if not hasattr(grid, "transition_table") or not hasattr(grid, "decision_states"):
        raise InvalidInputError(
            f"policy {policy} needs a grid world env with a transition table, not "
            f"{env.spec.id if env.spec else env}; use --env offbench/GridWorld-4x8-v0"
        )
    return grid


def shortest_path(next_state: np.ndarray, allowed: np.ndarray, start: int, goal: int
                  ) -> list[tuple[int, int]] | None:
    """A shortest start-to-goal path over the ``allowed`` (S, A) pairs, as pairs, or None."""
    parent: dict[int, tuple[int, int]] = {start: (-1, -1)}
    frontier = [start]
    while frontier and goal not in parent:
        reached = []
        for s in frontier:
            for a in np.flatnonzero(allowed[s]):
                t = int(next_state[s, a])
                if t not in parent:
                    parent[t] = (s, int(a))
                    reached.append(t)
        frontier = reached
    if goal not in parent:
        return None
    path, state = [], goal
    while state != start:
        s, a = parent[state]
        path.append((s, a))
        state = s
    return path[::-1]


def detour_pairs(grid, rng: np.random.Generator) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """(allowed (S, A) bool, guaranteed path): every shortest path broken, the goal reachable."""
    next_state, _, _ = grid.transition_table()
    allowed = np.zeros(next_state.shape, dtype=bool)
    allowed[grid.decision_states()] = True
    start, goal = grid.start_state, grid.goal_state
    path = shortest_path(next_state, allowed, start, goal)
    best = len(path)
    while len(path) == best:
        for i in rng.permutation(len(path)):
            s, a = path[i]
            allowed[s, a] = False
            if shortest_path(next_state, allowed, start, goal) is not None:
                break
            allowed[s, a] = True  # this pair is the only way on: keep it
        else:
            raise InvalidInputError(
                "this grid has no start-to-goal path other than the shortest ones: "
                "pass --opt detour=false"
            )
        path = shortest_path(next_state, allowed, start, goal)
    return allowed, path


def choose_pairs(grid, opts: CoverageOptions, rng: np.random.Generator
                 ) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """The (k, 2) sorted pairs of the dataset and the guaranteed path (empty without detour)."""
    next_state, _, terminal = grid.transition_table()
    states = grid.decision_states()
    allowed = np.zeros(next_state.shape, dtype=bool)
    allowed[states] = True
    path: list[tuple[int, int]] = []
    if opts.detour:
        allowed, path = detour_pairs(grid, rng)
    chosen = np.zeros_like(allowed)
    for s, a in path:
        chosen[s, a] = True
    chosen |= allowed & terminal[next_state]
    keep = max(int(chosen.sum()), round(opts.coverage * states.size * next_state.shape[1]))
    others = np.argwhere(allowed & ~chosen)
    fill = rng.permutation(len(others))[: max(0, keep - int(chosen.sum()))]
    chosen[tuple(others[fill].T)] = True
    return np.argwhere(chosen), path


def _recipe(grid, policy: str, observations, actions, horizon: int) -> dict:
    support = support_from_data(grid, np.asarray(observations), np.asarray(actions))
    refs = references(grid, support, horizon)
    best = refs["support_optimal"]
    return {
        "algorithm_name": policy,
        "observation": grid.observation,
        "pairs_in_dataset": refs["pairs_in_support"],
        "valid_pairs": refs["valid_pairs"],
        "coverage_measured": round(refs["coverage"], 4),
        "pairs": np.argwhere(support).tolist(),
        "shortest_path_length": grid.shortest_path_length(),
        "support_optimal_return": best["return"],
        "support_optimal_reaches_goal": best["reaches_goal"],
        "support_optimal_states": best["states"],
        "horizon": horizon,
    }


def _horizon(env: gym.Env) -> int:
    return int(env.spec.max_episode_steps or 100) if env.spec else 100


@takes(CoverageOptions)
def collect_gridworld_coverage(
    env: gym.Env,
    steps: int,
    seed: int,
    recorder: EpisodeRecorder,
    on_episode: Callable[[float], None],
    opts: CoverageOptions,
) -> dict:
    """Record ``steps`` one-step samples drawn uniformly from a coverage-controlled pair set."""
    grid = _grid(env, "gridworld-coverage")
    next_state, reward, terminal = grid.transition_table()
    rng = np.random.default_rng(seed)
    subset, path = choose_pairs(grid, opts, rng)
    if steps < len(subset):
        raise InvalidInputError(
            f"--steps {steps} cannot hold the {len(subset)} chosen pairs once each: "
            f"collect at least {len(subset)} steps"
        )
    # Every chosen pair appears at least once (a shuffled first pass), then uniform draws.
    order = np.concatenate([rng.permutation(len(subset)),
                            rng.integers(0, len(subset), size=steps - len(subset))])
    obs, acts = [], []
    for i in order:
        s, a = (int(x) for x in subset[i])
        s2 = int(next_state[s, a])
        term = bool(terminal[s2])
        recorder.reset(grid.state_to_obs(s))
        recorder.step(a, float(reward[s, a]), grid.state_to_obs(s2), term, not term)
        obs.append(grid.state_to_obs(s))
        acts.append(a)
        on_episode(float(reward[s, a]))
    recipe = _recipe(grid, "gridworld-coverage", obs, acts, _horizon(env))
    recipe.update(coverage=opts.coverage, detour=opts.detour,
                  guaranteed_path=[list(p) for p in path])
    return recipe


@takes(NoisyExpertOptions)
def collect_gridworld_noisy_expert(
    env: gym.Env,
    steps: int,
    seed: int,
    recorder: EpisodeRecorder,
    on_episode: Callable[[float], None],
    opts: NoisyExpertOptions,
) -> dict:
    """Record epsilon-greedy episodes of the exact optimal policy until ``steps`` are taken."""
    grid = _grid(env, "gridworld-noisy-expert")
    greedy = grid.q_star().argmax(axis=1)
    rng = np.random.default_rng(seed)
    obs, acts, episode = [], [], 0
    while len(acts) < steps:
        ob, _ = env.reset(seed=seed + episode)
        recorder.reset(ob)
        total, done = 0.0, False
        while not done and len(acts) < steps:
            state = int(grid.obs_to_state(ob))
            explore = rng.random() < opts.epsilon
            action = int(rng.integers(env.action_space.n)) if explore else int(greedy[state])
            next_ob, r, term, trunc, _ = env.step(action)
            recorder.step(action, r, next_ob, term, trunc)
            obs.append(ob)
            acts.append(action)
            total, done, ob = total + float(r), term or trunc, next_ob
        on_episode(total)
        episode += 1
    recipe = _recipe(grid, "gridworld-noisy-expert", obs, acts, _horizon(env))
    recipe.update(epsilon=opts.epsilon)
    return recipe
