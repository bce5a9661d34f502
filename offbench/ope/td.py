"""TD error of the agent's own Q on (held-out) transitions, against the policy's backup:

    mean over transitions of (Q(s, a) - r - gamma (1 - d) Q(s', pi(s')))^2

with gamma the agent's own (d3rlpy's ``td_error_scorer``). A selection score: lower is
better; it says how self-consistent Q is on the data, not how good the policy is."""

from __future__ import annotations

from typing import Any

import numpy as np

from offbench.ope.base import EstimateResult, policy_actions, policy_q, rows


def agent_gamma(policy: Any, default: float = 0.99) -> float:
    """The discount the agent trained with (its config's), else ``default``."""
    return float(getattr(getattr(policy, "config", None), "gamma", default))


class TDError:
    name = "td"
    needs_q = True
    estimates_value = False
    higher_is_better = False

    def estimate(self, policy: Any, dataset: Any, heldout: np.ndarray | None = None
                 ) -> EstimateResult:
        idx = rows(dataset, heldout)
        gamma = agent_gamma(policy)
        obs = np.asarray(dataset.observations)[idx]
        nxt = np.asarray(dataset.next_observations)[idx]
        q = policy_q(policy, obs)
        q_sa = q[np.arange(len(idx)), np.asarray(dataset.actions, dtype=np.int64)[idx]]
        q_next = policy_q(policy, nxt)
        backup = q_next[np.arange(len(idx)), policy_actions(policy, nxt)]
        done = np.asarray(dataset.terminations, dtype=np.float64)[idx]
        target = np.asarray(dataset.rewards, dtype=np.float64)[idx] + gamma * (1 - done) * backup
        err = (q_sa - target) ** 2
        return EstimateResult(self.name, float(err.mean()),
                              details={"transitions": int(idx.size), "gamma": gamma,
                                       "heldout": heldout is not None})
