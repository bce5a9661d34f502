"""The grid world: dynamics, time limit, layouts, and exact ground truth."""

from __future__ import annotations

import importlib
import warnings
from collections import deque

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import offbench.envs
from offbench.envs.gridworld import DEFAULT_LAYOUT, GridWorldEnv
from offbench.errors import OffbenchError

ENV_ID = "offbench/GridWorld-4x8-v0"
UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3
# One shortest path through DEFAULT_LAYOUT, written out by hand from the map.
OPTIMAL_ACTIONS = [DOWN, DOWN, RIGHT, RIGHT, DOWN, RIGHT, RIGHT, UP, UP, UP,
                   RIGHT, RIGHT, DOWN, DOWN, DOWN, RIGHT]  # fmt: skip


def bfs_length(rows: list[str] | tuple[str, ...]) -> int:
    """Shortest start-to-goal path on a text map, independent of the env code."""
    cells = {(r, c): ch for r, row in enumerate(rows) for c, ch in enumerate(row)}
    start = next(p for p, ch in cells.items() if ch == "S")
    dist, queue = {start: 0}, deque([start])
    while queue:
        r, c = queue.popleft()
        if cells[r, c] == "G":
            return dist[r, c]
        for nxt in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if cells.get(nxt, "#") != "#" and nxt not in dist:
                dist[nxt] = dist[r, c] + 1
                queue.append(nxt)
    raise AssertionError("goal unreachable")


def rollout(env: gym.Env, actions, seed=None):
    obs, _ = env.reset(seed=seed)
    steps = [(obs, 0.0, False, False)]
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(a)
        steps.append((obs, reward, terminated, truncated))
    return steps


def test_passes_gymnasium_env_checker():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(GridWorldEnv(), skip_render_check=True)
        # Through make, so the checker has a spec to re-create the env in each render mode.
        check_env(gym.make(ENV_ID, render_mode="ansi").unwrapped, skip_render_check=False)


def test_gym_make_gives_one_hot_start_and_time_limit():
    env = gym.make(ENV_ID)
    assert env.spec.max_episode_steps == 100
    assert env.observation_space.shape == (32,) and env.observation_space.dtype == np.float32
    assert env.action_space.n == 4
    obs, info = env.reset(seed=0)
    expected = np.zeros(32, np.float32)
    expected[0] = 1.0
    np.testing.assert_array_equal(obs, expected)
    assert info["state"] == 0


def test_reimporting_registration_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(offbench.envs)
    assert ENV_ID in gym.registry


def test_walls_and_borders_keep_the_agent_in_place():
    env = GridWorldEnv()
    env.reset()
    for action in (UP, LEFT):  # border at the top-left corner
        obs, reward, terminated, truncated, info = env.step(action)
        assert info["state"] == 0 and obs.argmax() == 0
        assert (reward, terminated, truncated) == (-1.0, False, False)
    env.step(RIGHT)
    assert env.step(DOWN)[4]["state"] == 1  # (1, 1) is a wall
    env.step(RIGHT)
    assert env.step(RIGHT)[4]["state"] == 2  # (0, 3) is a wall
    assert env.step(DOWN)[4]["state"] == 10  # free cell (1, 2)


def test_reaching_the_goal_terminates_with_minus_one_per_step():
    env = GridWorldEnv()
    steps = rollout(env, OPTIMAL_ACTIONS)
    assert [s[1] for s in steps[1:]] == [-1.0] * 16
    assert [s[2] for s in steps[1:]] == [False] * 15 + [True]
    assert steps[-1][0].argmax() == 31  # goal at the bottom-right, (3, 7)
    assert not any(s[3] for s in steps)


def test_time_limit_truncates_without_terminating():
    env = gym.make(ENV_ID)
    steps = rollout(env, [UP] * 100, seed=0)
    assert [s[3] for s in steps[1:]] == [False] * 99 + [True]
    assert not any(s[2] for s in steps)
    assert sum(s[1] for s in steps) == -100.0


def test_same_seed_and_actions_give_identical_rollouts():
    actions = np.random.default_rng(7).integers(0, 4, size=150)
    a = rollout(gym.make(ENV_ID), actions, seed=3)
    b = rollout(gym.make(ENV_ID), actions, seed=3)
    assert len(a) == len(b)
    for (obs_a, *rest_a), (obs_b, *rest_b) in zip(a, b, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert rest_a == rest_b


@pytest.mark.parametrize("gamma", [0.99, 0.9, 0.5])
def test_q_star_satisfies_bellman_optimality(gamma):
    env = GridWorldEnv(gamma=gamma)
    next_state, reward, terminal = env.transition_table()
    q = env.q_star()
    assert q.shape == (32, 4) and env.v_star().shape == (32,)
    target = reward + gamma * (1.0 - terminal[next_state]) * q.max(axis=1)[next_state]
    np.testing.assert_allclose(q, target, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(env.v_star(), q.max(axis=1))


def test_q_star_matches_hand_computed_discounted_path_costs():
    gamma = 0.99
    env = GridWorldEnv(gamma=gamma)
    v = env.v_star()

    def cost(n):  # n steps of -1
        return -(1 - gamma**n) / (1 - gamma)

    assert v[0] == pytest.approx(cost(16), abs=1e-10)
    assert v[3 * 8 + 6] == pytest.approx(-1.0, abs=1e-12)  # next to the goal
    assert v[7] == pytest.approx(cost(5), abs=1e-10)  # dead end (0, 7)
    q0 = env.q_star()[0]
    # Up and left bump the border (one wasted step); down and right are both optimal.
    np.testing.assert_allclose(q0, [cost(17), cost(16), cost(17), cost(16)], atol=1e-10)
    assert np.all(env.q_star()[env._wall] == 0) and np.all(env.q_star()[31] == 0)


def test_optimal_return_is_minus_bfs_shortest_path():
    env = GridWorldEnv()
    assert bfs_length(DEFAULT_LAYOUT) == 16
    assert env.optimal_return() == -16.0 == -env.shortest_path_length()
    for rows in (["S..", "##.", "G.."], ["S#G", "..."], ["SG"]):
        assert GridWorldEnv(layout=rows).optimal_return() == -bfs_length(rows)


def test_custom_layout_and_rewards():
    env = gym.make(ENV_ID, layout="\n  S.#\n  ..G\n", step_reward=0.0, goal_reward=1.0, gamma=0.9)
    assert env.observation_space.shape == (6,)
    base = env.unwrapped
    assert (base.rows, base.cols) == (2, 3)
    np.testing.assert_array_equal(base.valid_states(), [0, 1, 3, 4, 5])
    np.testing.assert_array_equal(base.decision_states(), [0, 1, 3, 4])
    assert base.v_star()[0] == pytest.approx(0.9**2, abs=1e-12)  # 3 steps, reward 1 at the end
    assert base.optimal_return() == 1.0
    steps = rollout(env, [DOWN, RIGHT, RIGHT], seed=0)
    assert [s[1:3] for s in steps[1:]] == [(0.0, False), (0.0, False), (1.0, True)]


@pytest.mark.parametrize(
    ("layout", "words"),
    [
        (["...", "..G"], "0 'S'"),
        (["S.G", "..G"], "2 'G'"),
        (["S...", "..G"], "different lengths"),
        (["S.x", "..G"], "unknown characters"),
        (["S#.", "#.G"], "no path"),
        ([], "empty"),
    ],
)
def test_malformed_layout_raises_one_clear_line(layout, words):
    with pytest.raises(OffbenchError) as err:
        GridWorldEnv(layout=layout)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_bad_gamma_is_refused():
    with pytest.raises(OffbenchError, match="gamma"):
        GridWorldEnv(gamma=1.0)


def test_state_obs_round_trip_and_walls_never_occupied():
    env = GridWorldEnv()
    states = env.valid_states()
    assert len(states) == 32 - "".join(DEFAULT_LAYOUT).count("#") == 23
    obs = env.state_to_obs(states)
    assert obs.shape == (23, 32) and obs.dtype == np.float32
    np.testing.assert_array_equal(env.obs_to_state(obs), states)
    assert env.obs_to_state(env.state_to_obs(5)) == 5
    rng = np.random.default_rng(0)
    env.reset()
    visited = {0}
    for a in rng.integers(0, 4, size=2000):
        obs, _, terminated, _, info = env.step(a)
        visited.add(info["state"])
        if terminated:
            env.reset()
    assert visited == set(states.tolist())  # a long random walk reaches every free cell


def test_reset_at_a_chosen_state_and_ansi_render():
    env = GridWorldEnv(render_mode="ansi")
    obs, info = env.reset(options={"state": 30})
    assert info["state"] == 30 and obs.argmax() == 30
    assert env.render().splitlines()[3] == ".#...#AG"
    assert env.step(RIGHT)[2] is True
    with pytest.raises(OffbenchError, match="wall"):
        env.reset(options={"state": 3})


ROWCOL_ID = "offbench/GridWorld-4x8-rowcol-v0"


def test_rowcol_variant_passes_gymnasium_env_checker():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(GridWorldEnv(observation="rowcol"), skip_render_check=True)
        check_env(gym.make(ROWCOL_ID, render_mode="ansi").unwrapped, skip_render_check=False)


def test_rowcol_observations_are_normalized_coordinates():
    env = gym.make(ROWCOL_ID)
    assert env.observation_space.shape == (2,) and env.spec.max_episode_steps == 100
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0.0, 0.0])
    obs, reward, *_ = env.step(DOWN)
    np.testing.assert_allclose(obs, [1 / 3, 0.0])
    grid = env.unwrapped
    states = grid.valid_states()
    np.testing.assert_array_equal(grid.obs_to_state(grid.state_to_obs(states)), states)
    np.testing.assert_allclose(grid.state_to_obs(grid.goal_state), [1.0, 1.0])
    # neighbours are nearer than far cells, which one-hot observations cannot say
    near = np.linalg.norm(grid.state_to_obs(0) - grid.state_to_obs(1))
    far = np.linalg.norm(grid.state_to_obs(0) - grid.state_to_obs(grid.goal_state))
    assert near < far
    with pytest.raises(OffbenchError, match="observation="):
        GridWorldEnv(observation="pixels")


def test_rowcol_same_seed_rollouts_are_identical_and_match_one_hot_dynamics():
    actions = np.random.default_rng(11).integers(0, 4, size=150)
    a = rollout(gym.make(ROWCOL_ID), actions, seed=5)
    b = rollout(gym.make(ROWCOL_ID), actions, seed=5)
    onehot = rollout(gym.make(ENV_ID), actions, seed=5)
    grid, cells = gym.make(ROWCOL_ID).unwrapped, GridWorldEnv()
    for (obs_a, *rest_a), (obs_b, *rest_b), (obs_h, *rest_h) in zip(a, b, onehot, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert rest_a == rest_b == rest_h
        assert grid.obs_to_state(obs_a) == cells.obs_to_state(obs_h)
