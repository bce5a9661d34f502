"""Offline policy evaluation: exact checks on the grid world, hand-computed scores, registry.

The grid-world tests build datasets straight from the env's exact transition table (one
transition per episode, as the ``gridworld-uniform`` collector does), so V^pi is known
exactly by tabular policy evaluation.
"""

from __future__ import annotations

import types

import gymnasium as gym
import numpy as np
import pytest

from offbench.data.dataset import Dataset
from offbench.envs.gridworld import GridWorldEnv
from offbench.errors import InvalidInputError, UnknownIdError
from offbench.ope import get_estimator, register, registry
from offbench.ope.exact import exact_value, policy_evaluation
from offbench.ope.fqe import FQE, FQEConfig

GAMMA = 0.99
# 30 target copies: the Bellman iteration of a policy whose paths to the goal are <= 16
# steps has converged exactly after 16, so what is left is regression error alone
# (measured: 2e-4 on |V| ~ 8.7). 0.25 is ~3% of |V|, a margin for other torch builds.
FQE_TEST = FQEConfig(updates=3000, target_every=100, gamma=GAMMA, seed=0)
FULL_TOLERANCE = 0.25
# Where the policy leaves the data, its true value is that of staying forever in place,
# -1 / (1 - gamma) = -100; FQE never regresses Q there and extrapolates from in-data
# values (-1 ... -16). An error below 50 would mean FQE "knew" an unseen pair's value.
NARROW_MIN_ERROR = 50.0


def grid_dataset(env: GridWorldEnv, pairs: list[tuple[int, int]], repeats: int = 4) -> Dataset:
    """One-step episodes of ``pairs`` (state, action), from the exact transition table."""
    nxt, rew, term = env.transition_table()
    s = np.array([p[0] for p in pairs] * repeats)
    a = np.array([p[1] for p in pairs] * repeats, dtype=np.int64)
    ns = nxt[s, a]
    return Dataset("test/grid/exact-v0", env.state_to_obs(s), a, rew[s, a].astype(np.float32),
                   env.state_to_obs(ns), term[ns], ~term[ns], np.arange(len(s)),
                   env.observation_space, env.action_space, {})


class TablePolicy:
    """A deterministic policy given as one action per cell."""

    def __init__(self, env: GridWorldEnv, actions: np.ndarray) -> None:
        self.env, self.actions = env, np.asarray(actions)

    def act(self, obs):
        return self.actions[np.atleast_1d(self.env.obs_to_state(np.asarray(obs)))]


def optimal_path(env: GridWorldEnv) -> list[tuple[int, int]]:
    q, s, path = env.q_star(), env.start_state, []
    while s != env.goal_state:
        a = int(q[s].argmax())
        path.append((s, a))
        s = int(env.transition_table()[0][s, a])
    return path


def test_policy_evaluation_of_the_optimal_policy_is_v_star():
    env = GridWorldEnv(gamma=GAMMA)
    nxt, rew, term = env.transition_table()
    v = policy_evaluation(nxt, rew, term, env.q_star().argmax(axis=1), GAMMA)
    assert np.allclose(v, env.v_star(), atol=1e-9)
    # a policy walking into a wall forever: -1 / (1 - gamma) in every decision state
    v_up = policy_evaluation(nxt, rew, term, np.zeros(env.num_cells, dtype=np.int64), GAMMA)
    assert v_up[env.start_state] == pytest.approx(-1 / (1 - GAMMA))


@pytest.mark.slow
def test_fqe_recovers_v_pi_on_full_coverage_data():
    env = GridWorldEnv(gamma=GAMMA)
    pairs = [(s, a) for s in env.decision_states() for a in range(4)]
    data = grid_dataset(env, pairs)
    policy = TablePolicy(env, env.q_star().argmax(axis=1))
    truth = exact_value(env, policy, data, GAMMA)["value"]
    est = FQE(FQE_TEST).estimate(policy, data)
    assert abs(est.value - truth) < FULL_TOLERANCE, (est.value, truth)
    assert est.details["config"]["updates"] == 3000  # the protocol is recorded


@pytest.mark.slow
def test_fqe_fails_where_the_policy_leaves_narrow_data():
    env = GridWorldEnv(gamma=GAMMA)
    path = optimal_path(env)
    data = grid_dataset(env, path, repeats=20)
    data.episode_starts = np.arange(0, len(data), len(path))  # episodes start at S
    on_data = TablePolicy(env, env.q_star().argmax(axis=1))
    leaves = on_data.actions.copy()
    leaves[env.start_state] = 0  # up, into the map's edge: stays at S forever
    assert (env.start_state, 0) not in path
    errors = {}
    for name, policy in (("on", TablePolicy(env, on_data.actions)), ("off", TablePolicy(env, leaves))):
        truth = exact_value(env, policy, data, GAMMA)["value"]
        errors[name] = abs(FQE(FQE_TEST).estimate(policy, data).value - truth)
    assert errors["on"] < FULL_TOLERANCE, errors  # the path's own policy: data covers it
    assert errors["off"] > NARROW_MIN_ERROR, errors  # the honest failure


def tiny_dataset() -> Dataset:
    """Three hand-made transitions in two episodes (starts 0 and 2)."""
    box = gym.spaces.Box(0.0, 1.0, (2,), np.float32)
    return Dataset("test/tiny-v0", np.array([[1, 0], [0, 1], [1, 0]], np.float32),
                   np.array([0, 1, 1]), np.array([1.0, 0.0, 0.0], np.float32),
                   np.array([[0, 1], [1, 0], [0, 1]], np.float32),
                   np.array([False, False, True]), np.array([False, False, False]),
                   np.array([0, 2]), box, gym.spaces.Discrete(2),
                   {"ref_min_score": 0.0, "ref_max_score": 10.0})


class TinyAgent:
    """Q([1,0]) = [1, 3], Q([0,1]) = [2, 0.5]; greedy; gamma 0.5."""

    config = types.SimpleNamespace(gamma=0.5)

    def q_values(self, obs):
        obs = np.asarray(obs)
        return obs[:, :1] * np.array([1.0, 3.0]) + obs[:, 1:] * np.array([2.0, 0.5])

    def act(self, obs):
        return self.q_values(obs).argmax(axis=1)


def test_td_error_is_the_hand_computed_mean_square():
    # t0: Q=1, y = 1 + .5 * Q([0,1], 0) = 2   -> 1
    # t1: Q=.5, y = 0 + .5 * Q([1,0], 1) = 1.5 -> 1
    # t2: Q=3, y = 0 (terminal)                -> 9
    td = get_estimator("td")
    assert td.estimate(TinyAgent(), tiny_dataset()).value == pytest.approx(11 / 3)
    assert td.estimate(TinyAgent(), tiny_dataset(), heldout=np.array([1, 2])).value == 5.0
    assert td.higher_is_better is False and td.needs_q


def test_action_agreement_and_initial_q_by_hand():
    # greedy actions [1, 0, 1] against the data's [0, 1, 1]
    assert get_estimator("agree").estimate(TinyAgent(), tiny_dataset()).value == pytest.approx(1 / 3)
    init = get_estimator("init_q").estimate(TinyAgent(), tiny_dataset())
    assert init.value == 3.0 and init.normalized == 30.0  # both starts are [1, 0]


def test_q_estimators_refuse_an_agent_without_q_values():
    class Policy:
        def act(self, obs):
            return np.zeros(len(obs), dtype=np.int64)

    with pytest.raises(InvalidInputError, match="q_values"):
        get_estimator("td").estimate(Policy(), tiny_dataset())


def test_registry_finds_builtins_and_a_users_estimator(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))  # undone after
    assert get_estimator("fqe", config=FQEConfig(updates=5)).config.updates == 5
    register("mine", "tests.test_ope:Constant")
    assert registry.estimator_names()[-1] == "mine"
    with pytest.raises(InvalidInputError, match="already"):
        register("mine", "tests.test_ope:Other")
    mine = get_estimator("mine")
    assert mine.estimate(TinyAgent(), tiny_dataset()).value == 7.0
    with pytest.raises(UnknownIdError, match="Did you mean 'fqe'"):
        get_estimator("fqee")
    with pytest.raises(InvalidInputError, match="Estimator"):
        get_estimator("tests.test_ope:TinyAgent")


class Constant:
    name, needs_q, estimates_value, higher_is_better = "mine", False, True, True

    def estimate(self, policy, dataset, heldout=None):
        from offbench.ope import EstimateResult

        return EstimateResult(self.name, 7.0)


def test_dope_metrics_by_hand():
    from offbench.ope.metrics import dope_metrics, ranks, spearman

    # estimates rank the policies 1, 2, 3; online 1, 3, 2: d = (0, -1, 1), rho = 1 - 6*2/24
    m = dope_metrics([1.0, 2.0, 3.0], [10.0, 30.0, 20.0])
    assert m["spearman"] == pytest.approx(0.5)
    assert m["regret_at_1"] == 10.0  # picks the third (20) where the oracle gets 30
    assert m["abs_error"] == pytest.approx((9 + 28 + 17) / 3)
    # lower-is-better scores are negated: the lowest TD error (0.1) is picked
    td = dope_metrics([0.3, 0.1, 0.2], [10.0, 30.0, 20.0], higher_is_better=False, value=False)
    assert td["regret_at_1"] == 0.0 and td["spearman"] == pytest.approx(1.0)
    assert td["abs_error"] is None
    assert list(ranks(np.array([5.0, 1.0, 5.0]))) == [2.5, 1.0, 2.5]
    assert spearman(np.ones(4), np.arange(4.0)) is None  # a constant estimator ranks nothing
    assert dope_metrics([1.0, 2.0], [1.0, 2.0]) is None  # fewer than 3 policies


def test_exact_value_from_the_start_state():
    env = GridWorldEnv(gamma=GAMMA)
    data = grid_dataset(env, [(s, 0) for s in env.decision_states()])
    policy = TablePolicy(env, env.q_star().argmax(axis=1))
    start = env.state_to_obs(np.array([env.start_state]))
    truth = exact_value(env, policy, data, GAMMA, initial=start)
    # the optimal 16-step path: sum of -gamma^t for t < 16
    assert truth["value"] == pytest.approx(-(1 - GAMMA**16) / (1 - GAMMA))
    assert truth["value"] == truth["start_value"]


def test_an_installed_plugin_is_found_through_the_entry_point_group(monkeypatch):
    monkeypatch.setattr(registry, "_plugins", lambda: {"const": "tests.test_ope:Constant"})
    assert "const" in registry.estimator_names()
    assert get_estimator("const").estimate(TinyAgent(), tiny_dataset()).value == 7.0
