"""Coverage-controlled grid-world datasets and their exact references (Q_bc, support optimum)."""

from __future__ import annotations

import json
from collections import deque

import numpy as np
import pytest

from offbench.data import catalog, load_dataset
from offbench.envs import GRIDWORLD_ID, GRIDWORLD_ROWCOL_ID, GridWorldEnv
from offbench.envs.support import (
    batch_constrained_q,
    references,
    support_from_data,
    support_optimal,
)
from offbench.errors import OffbenchError

ENTRIES = catalog.load_catalog()
NEW = {name: f"offbench/gridworld/{name}-v1" for name in ("partial", "full", "narrow")}
NEW.update({f"{k}-rowcol": v.replace("-v1", "-rowcol-v1") for k, v in dict(NEW).items()})


def bfs_over_transitions(observations, actions, next_observations, start_obs, is_goal) -> int:
    """Fewest steps from the start to the goal following only the data's own transitions.

    Independent of the env and of offbench's support code: nodes are observation bytes.
    """
    edges: dict[bytes, set[bytes]] = {}
    for o, o2 in zip(observations, next_observations, strict=True):
        edges.setdefault(o.tobytes(), set()).add(o2.tobytes())
    start = np.asarray(start_obs, np.float32).tobytes()
    dist, queue = {start: 0}, deque([start])
    while queue:
        node = queue.popleft()
        if is_goal(node):
            return dist[node]
        for nxt in edges.get(node, ()):
            if nxt not in dist:
                dist[nxt] = dist[node] + 1
                queue.append(nxt)
    return -1


def next_observations(ds) -> np.ndarray:
    """s' of every step: the next step's observation, or the episode's final observation."""
    obs = ds.observations.reshape(len(ds), -1)
    nxt = np.empty_like(obs)
    nxt[:-1] = obs[1:]
    ends = np.flatnonzero(ds.terminations | ds.truncations)
    nxt[ends] = ds.final_observations.reshape(len(ends), -1)
    return nxt


def installed(did):
    return load_dataset(did, download=True)


@pytest.mark.parametrize("name", ["partial", "partial-rowcol"])
def test_partial_support_has_a_start_to_goal_path_longer_than_the_shortest(name):
    ds = installed(NEW[name])
    env = GridWorldEnv(observation="rowcol" if "rowcol" in name else "onehot")
    goal = env.state_to_obs(env.goal_state).astype(np.float32).tobytes()
    obs = ds.observations.reshape(len(ds), -1)
    length = bfs_over_transitions(obs, ds.actions, next_observations(ds),
                                  env.state_to_obs(env.start_state), lambda n: n == goal)
    assert length > env.shortest_path_length() == 16  # a path, and the shortcut is out
    support = support_from_data(env, obs, ds.actions)
    coverage = support[env.decision_states()].mean()
    assert 0.5 <= coverage <= 0.7
    best = references(env, support, 100)["support_optimal"]
    assert best["reaches_goal"] and best["return"] == -length
    assert ds.metadata["recipe"]["support_optimal_return"] == -length


def test_full_and_narrow_coverage_and_the_old_v0_has_no_path():
    full = installed(NEW["full"])
    env = GridWorldEnv()
    support = support_from_data(env, full.observations, full.actions)
    assert support[env.decision_states()].all()
    narrow = installed(NEW["narrow"])
    assert narrow.num_episodes >= 3 and narrow.terminations.any()
    assert support_from_data(env, narrow.observations, narrow.actions).mean() < 0.4
    v0 = installed("offbench/gridworld/random-v0")
    old = references(env, support_from_data(env, v0.observations, v0.actions), 100)
    assert old["support_optimal"]["return"] == -100 and not old["support_optimal"]["reaches_goal"]


def test_both_encodings_hold_the_same_transitions():
    for name in ("partial", "full", "narrow"):
        a, b = installed(NEW[name]), installed(NEW[f"{name}-rowcol"])
        ea, eb = GridWorldEnv(), GridWorldEnv(observation="rowcol")
        np.testing.assert_array_equal(ea.obs_to_state(a.observations),
                                      eb.obs_to_state(b.observations))
        np.testing.assert_array_equal(a.actions, b.actions)
        assert a.observations.shape[1:] == (32,) and b.observations.shape[1:] == (2,)
        assert (a.metadata["env_id"], b.metadata["env_id"]) == (GRIDWORLD_ID, GRIDWORLD_ROWCOL_ID)


def test_catalog_says_encoding_coverage_support_optimum_and_supersedes_v0():
    for name, did in NEW.items():
        e = ENTRIES[did]
        assert e["observation"] == ("rowcol" if "rowcol" in name else "onehot")
        assert e["support_optimal_reaches_goal"] and "support_optimal_source" in e
    assert ENTRIES[NEW["full"]]["coverage"] == 1.0
    assert ENTRIES[NEW["partial"]]["support_optimal_return"] < ENTRIES[NEW["full"]]["ref_max_score"]
    old = ENTRIES["offbench/gridworld/random-v0"]
    assert old["superseded_by"] == NEW["partial"] and "no start-to-goal path" in old[
        "superseded_reason"]
    assert old["support_optimal_return"] == -100.0


def _tables(env):
    next_state, reward, terminal = env.transition_table()
    decision = np.zeros(env.num_cells, dtype=bool)
    decision[env.decision_states()] = True
    return next_state, reward, terminal, decision


@pytest.mark.parametrize("gamma", [0.99, 0.9])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_q_bc_satisfies_its_restricted_bellman_equation(gamma, seed):
    env = GridWorldEnv(gamma=gamma)
    next_state, reward, terminal, decision = _tables(env)
    support = (np.random.default_rng(seed).random(next_state.shape) < 0.6) & decision[:, None]
    q_bc, v_bc = batch_constrained_q(next_state, reward, terminal, support, decision, gamma)
    stuck = reward[decision].min() / (1 - gamma)
    for s in np.flatnonzero(decision):
        in_data = np.flatnonzero(support[s])
        want_v = q_bc[s, in_data].max() if in_data.size else stuck
        assert abs(v_bc[s] - want_v) < 1e-8
        for a in range(4):
            s2 = next_state[s, a]
            target = reward[s, a] + gamma * (not terminal[s2]) * v_bc[s2]
            assert abs(q_bc[s, a] - target) < 1e-8
    assert np.all(q_bc[decision] <= env.q_star()[decision] + 1e-8)  # constrained: never above


def test_q_bc_equals_q_star_on_full_coverage_and_on_the_full_dataset():
    for gamma in (0.99, 0.5):
        env = GridWorldEnv(gamma=gamma)
        next_state, reward, terminal, decision = _tables(env)
        q_bc, _ = batch_constrained_q(next_state, reward, terminal,
                                      np.ones_like(next_state, bool), decision, gamma)
        np.testing.assert_allclose(q_bc, env.q_star(), atol=1e-8, rtol=0)
    env = GridWorldEnv()
    full = installed(NEW["full"])
    refs = references(env, support_from_data(env, full.observations, full.actions), 100)
    np.testing.assert_allclose(refs["q_bc"], refs["q_star"], atol=1e-8, rtol=0)
    assert refs["support_optimal"]["return"] == env.optimal_return() == -16


def test_support_optimal_on_hand_built_supports():
    env = GridWorldEnv()
    next_state, reward, terminal, decision = _tables(env)
    empty = np.zeros_like(next_state, bool)
    best = support_optimal(next_state, reward, terminal, empty, decision, 0, 100)
    assert best == {"return": -100.0, "reaches_goal": False, "steps": 0, "states": [0],
                    "actions": []}
    # exactly the hand-written optimal path: return -16, that path back
    path = np.zeros_like(empty)
    state, actions = 0, [1, 1, 3, 3, 1, 3, 3, 0, 0, 0, 3, 3, 1, 1, 1, 3]
    for a in actions:
        path[state, a] = True
        state = next_state[state, a]
    best = support_optimal(next_state, reward, terminal, path, decision, 0, 100)
    assert best["return"] == -16 and best["actions"] == actions and best["reaches_goal"]
    # the same path with a time limit shorter than it cannot reach the goal
    assert support_optimal(next_state, reward, terminal, path, decision, 0, 10)["return"] == -10


def test_sampler_options_are_checked_before_collecting(tmp_path, monkeypatch):
    from offbench.collect import collect

    monkeypatch.setenv("OFFBENCH_HOME", str(tmp_path))
    with pytest.raises(OffbenchError, match="detour=false"):
        collect(GRIDWORLD_ID, "gridworld-coverage", 100, 0, "t/g/bad-v0",
                options={"coverage": "1.0"})
    with pytest.raises(OffbenchError, match="at least"):
        collect(GRIDWORLD_ID, "gridworld-coverage", 10, 0, "t/g/bad-v0")
    with pytest.raises(OffbenchError, match="grid world"):
        collect("CartPole-v1", "gridworld-noisy-expert", 10, 0, "t/g/bad-v0")
    did = collect(GRIDWORLD_ROWCOL_ID, "gridworld-coverage", 200, 3, "t/g/small-v0",
                  options={"coverage": "0.5"})
    recipe = load_dataset(did).metadata["recipe"]
    assert recipe["observation"] == "rowcol" and recipe["support_optimal_reaches_goal"]
    assert recipe["support_optimal_return"] < -16 and json.dumps(recipe)
