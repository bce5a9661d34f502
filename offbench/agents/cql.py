"""CQL: discrete conservative Q-learning, CQL(H).

    y = r + gamma (1 - d) max_a' Q_hat(s', a')
    L(theta) = E_D[(y - Q_theta(s, a))^2]
             + cql_alpha * E_s[ logsumexp_a Q_theta(s, a) - Q_theta(s, a_data) ]

Kumar et al., "Conservative Q-Learning for Offline Reinforcement Learning", NeurIPS 2020
(eq. 4, the CQL(H) variant; discrete-action version as in their Atari experiments).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from offbench.agents.base import (
    TARGET_OPTIONS,
    AgentConfig,
    Batch,
    QAgent,
    option,
    pick,
    td_loss,
)
from offbench.agents.dql import DQL


def cql_penalty(q_all: Tensor, actions: Tensor) -> Tensor:
    """E_s[logsumexp_a Q(s, a) - Q(s, a_data)]: pushes down unseen actions, up seen ones."""
    return (torch.logsumexp(q_all, dim=-1) - pick(q_all, actions)).mean(-1)


@dataclass
class CQLConfig(AgentConfig):
    cql_alpha: float = option(1.0, "weight of the CQL(H) penalty (Kumar et al. 2020, Atari: 1.0)",
                              lo=0.0)


class CQL(QAgent):
    """DQN's TD loss plus the CQL(H) regularizer."""

    Config = CQLConfig
    stackable = True  # dim=-1 reductions only: stacked seeds train as one model
    supports = ("huber", *TARGET_OPTIONS)  # its own update keeps td_loss and after_update

    target = DQL.target  # DQN's backup: CQL changes the loss, not the target

    def update(self, batch: Batch) -> dict[str, Tensor]:
        with torch.no_grad():
            y = self.target(batch)
        q_all = self.q(batch.obs)
        q = pick(q_all, batch.actions)
        td = td_loss(q, y, self.config.huber)
        penalty = cql_penalty(q_all, batch.actions)
        loss = td + self.config.cql_alpha * penalty
        self.step(self.q_opt, loss)
        self.after_update()
        return {
            "loss": loss.detach(), "td_loss": td.detach(), "cql_penalty": penalty.detach(),
            "q_mean": q.detach().mean(-1),
        }
