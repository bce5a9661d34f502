"""The agent's own estimate of its value: mean over the dataset's initial states of
Q(s0, pi(s0)) (= max_a Q(s0, a) for a greedy agent). Only for agents with Q-values.
Offline learners are known to over- or underestimate exactly here (out-of-data actions),
so its exact error on the grid world is the interesting number."""

from __future__ import annotations

from typing import Any

import numpy as np

from offbench.ope.base import (
    EstimateResult,
    initial_observations,
    normalized,
    policy_actions,
    policy_q,
)
from offbench.ope.td import agent_gamma


class InitialQ:
    name = "init_q"
    needs_q = True
    estimates_value = True
    higher_is_better = True

    def estimate(self, policy: Any, dataset: Any, heldout: np.ndarray | None = None,
                 initial: np.ndarray | None = None) -> EstimateResult:
        obs = initial_observations(dataset, initial)
        q = policy_q(policy, obs)
        value = float(q[np.arange(len(obs)), policy_actions(policy, obs)].mean())
        return EstimateResult(self.name, value, normalized=normalized(dataset, value),
                              details={"initial_states": int(len(obs)),
                                       "gamma": agent_gamma(policy),
                                       "max_q": float(q.max(axis=1).mean())})

