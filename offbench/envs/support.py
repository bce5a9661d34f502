"""Exact references of a grid-world dataset: its support, Q_bc and the support-optimal return.

A dataset's *support* is the set of (state, action) pairs it contains. Two references follow
from it and the env's exact transition table, by pure dynamic programming (milliseconds):

- ``Q_bc``, the batch-constrained optimum: value iteration that backs up only through pairs
  in the support,

      Q_bc(s, a) = r(s, a) + gamma * (1 - done(s')) * V_bc(s'),
      V_bc(s)    = max over in-support a' of Q_bc(s, a'),

  the fixed point that in-sample learners (IQL as tau -> 1, DIQL at alpha = 1) approach
  (Fujimoto et al. 2019, "Off-Policy Deep RL without Exploration", section 4, for the
  batch-constrained MDP). A decision state with no in-support action cannot be left by an
  in-data policy, so its value is that of staying forever, ``min reward / (1 - gamma)``.
  Q_bc of an out-of-support pair is one backup of V_bc through the true transition: what
  the in-sample values imply for an action the data never showed.
- the *support-optimal return*: the best undiscounted return from the start, within the
  time limit, of a policy that takes only in-support actions (finite-horizon dynamic
  programming, so it is exact for any reward, discounting plays no part). A state with no
  in-support action scores ``min reward`` per remaining step, as an agent stuck there would.

The functions take plain arrays, so they serve the collector, the report and the tests alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def support_from_data(env, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(num_cells, num_actions) bool: which pairs occur in the data (``env``'s encoding)."""
    obs = np.asarray(observations).reshape(len(actions), -1)
    states = np.atleast_1d(env.obs_to_state(obs))
    support = np.zeros((env.num_cells, env.action_space.n), dtype=bool)
    support[states, np.asarray(actions, dtype=np.int64)] = True
    return support


def _floor(reward: np.ndarray, decision: np.ndarray) -> float:
    """The worst one-step reward of a decision state: the per-step cost of being stuck."""
    return float(reward[decision].min())


def batch_constrained_q(
    next_state: np.ndarray,
    reward: np.ndarray,
    terminal: np.ndarray,
    support: np.ndarray,
    decision: np.ndarray,
    gamma: float,
    tol: float = 1e-12,
    max_iters: int = 1_000_000,
) -> tuple[np.ndarray, np.ndarray]:
    """(Q_bc (S, A), V_bc (S,)) float64, to sup-norm change < ``tol``; see the module docstring.

    ``decision`` (S,) marks the states a transition can start from; the others (walls, the
    goal) keep value 0, as in ``value_iteration``, so full support gives exactly Q*.
    """
    support = np.asarray(support, dtype=bool) & decision[:, None]
    acts = support.any(axis=1)
    stuck = _floor(reward, decision) / (1.0 - gamma)
    continues = gamma * ~terminal[next_state]
    v = np.where(decision & ~acts, stuck, 0.0)
    for _ in range(max_iters):
        q = reward + continues * v[next_state]
        best = np.where(support, q, -np.inf).max(axis=1, initial=-np.inf)
        new_v = np.where(acts, best, np.where(decision, stuck, 0.0))
        delta = np.max(np.abs(new_v - v))
        v = new_v
        if delta < tol:
            return reward + continues * v[next_state], v
    raise RuntimeError(f"batch-constrained value iteration did not converge in {max_iters} "
                       "iterations")


def support_optimal(
    next_state: np.ndarray,
    reward: np.ndarray,
    terminal: np.ndarray,
    support: np.ndarray,
    decision: np.ndarray,
    start: int,
    horizon: int,
) -> dict[str, Any]:
    """The best undiscounted return from ``start`` in ``horizon`` steps using in-support pairs.

    Returns ``{"return", "reaches_goal", "steps", "states", "actions"}``: the return, whether
    the best policy ends in a terminal state, its length, and the path it takes (ties go to
    the lowest action number).
    """
    support = np.asarray(support, dtype=bool) & decision[:, None]
    acts = support.any(axis=1)
    floor = _floor(reward, decision)
    alive = ~terminal[next_state]
    values = [np.zeros(len(reward))]  # values[h]: best return with h steps left
    for h in range(1, horizon + 1):
        q = reward + alive * values[-1][next_state]
        best = np.where(support, q, -np.inf).max(axis=1, initial=-np.inf)
        values.append(np.where(acts, best, np.where(decision, h * floor, 0.0)))
    state, states, actions = int(start), [int(start)], []
    for h in range(horizon, 0, -1):
        if not acts[state]:
            break
        q = reward[state] + alive[state] * values[h - 1][next_state[state]]
        action = int(np.argmax(np.where(support[state], q, -np.inf)))
        actions.append(action)
        state = int(next_state[state, action])
        states.append(state)
        if terminal[state]:
            break
    return {"return": float(values[horizon][start]), "reaches_goal": bool(terminal[state]),
            "steps": len(actions), "states": states, "actions": actions}


def references(env, support: np.ndarray, horizon: int) -> dict[str, Any]:
    """Q*, Q_bc, V_bc and the support-optimal path of ``support`` on grid world ``env``."""
    next_state, reward, terminal = env.transition_table()
    decision = np.zeros(env.num_cells, dtype=bool)
    decision[env.decision_states()] = True
    q_bc, v_bc = batch_constrained_q(next_state, reward, terminal, support, decision, env.gamma)
    best = support_optimal(next_state, reward, terminal, support, decision, env.start_state,
                           horizon)
    return {"q_star": env.q_star(), "q_bc": q_bc, "v_bc": v_bc, "support_optimal": best,
            "coverage": float(support[decision].mean()),
            "pairs_in_support": int(support[decision].sum()),
            "valid_pairs": int(decision.sum() * support.shape[1])}
