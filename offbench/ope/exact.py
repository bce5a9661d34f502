"""Exact V^pi on the grid world: tabular policy evaluation on the env's known MDP.

For a deterministic policy pi on a deterministic tabular MDP (next state s' = T[s, a]):

    V^pi(s) = r(s, pi(s)) + gamma (1 - done(s')) V^pi(s'),   s' = T[s, pi(s)],

a linear system (I - gamma P_pi) V = r_pi, solved exactly (Sutton & Barto 2018, section
4.1). Rows of walls and of the goal are zero-reward self-loops in the env's table, so they
get V = 0 and the system stays non-singular for gamma < 1. Like the Q* of
:mod:`offbench.envs.gridworld`, the truth ignores the time limit (a truncation
bootstraps); a policy that never reaches the goal is worth min reward / (1 - gamma).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from offbench.envs import make_env
from offbench.envs.evaluate import env_id_of, env_kwargs_of
from offbench.envs.gridworld import GridWorldEnv
from offbench.errors import OffbenchError
from offbench.ope.base import initial_observations, policy_actions


def policy_evaluation(next_state: np.ndarray, reward: np.ndarray, terminal: np.ndarray,
                      actions: np.ndarray, gamma: float) -> np.ndarray:
    """V^pi (S,) float64 of the deterministic policy ``actions`` (S,) on a tabular MDP."""
    n = next_state.shape[0]
    s = np.arange(n)
    nxt = next_state[s, actions]
    p = np.zeros((n, n))
    np.add.at(p, (s, nxt), gamma * ~terminal[nxt])
    return np.linalg.solve(np.eye(n) - p, reward[s, actions])


def grid_env_of(dataset: Any) -> GridWorldEnv | None:
    """The grid world a dataset was collected on, or None for any other env."""
    try:
        env = make_env(env_id_of(dataset), **env_kwargs_of(dataset)).unwrapped
    except OffbenchError:
        return None
    return env if isinstance(env, GridWorldEnv) else None


def exact_value(env: GridWorldEnv, policy: Any, dataset: Any, gamma: float,
                initial: np.ndarray | None = None) -> dict[str, Any]:
    """The policy's exact V^pi at ``gamma``, averaged over the initial states the
    estimators value it from (``initial``, else the dataset's episode starts), and at the
    env's start state."""
    next_state, reward, terminal = env.transition_table()
    actions = np.zeros(env.num_cells, dtype=np.int64)
    states = env.decision_states()
    actions[states] = policy_actions(policy, env.state_to_obs(states))
    v = policy_evaluation(next_state, reward, terminal, actions, gamma)
    obs = initial_observations(dataset, initial)
    starts = np.atleast_1d(env.obs_to_state(obs.reshape(len(obs), -1)))
    return {"value": float(v[starts].mean()), "start_value": float(v[env.start_state]),
            "gamma": gamma, "v": v}
