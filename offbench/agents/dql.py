"""DQL: offline DQN, the unconstrained baseline.

    y = r + gamma (1 - d) max_a' Q_hat(s', a')
    L(theta) = E_D[(y - Q_theta(s, a))^2]        (Huber with ``huber=True``)

Mnih et al., "Human-level control through deep reinforcement learning", Nature 2015,
trained here on a fixed dataset with no environment interaction.
"""

from __future__ import annotations

import torch
from torch import Tensor

from offbench.agents.base import AgentConfig, Batch, QAgent, pick, td_loss


def dql_target(r: Tensor, d: Tensor, gamma: float, q_next_max: Tensor) -> Tensor:
    """r + gamma (1 - d) max_a' Q_hat(s', a')."""
    return r + gamma * (1.0 - d) * q_next_max


class DQL(QAgent):
    """Offline DQN with a target network."""

    Config = AgentConfig
    stackable = True  # dim=-1 reductions only: stacked seeds train as one model

    def update(self, batch: Batch) -> dict[str, Tensor]:
        with torch.no_grad():
            q_next = self.q_target(batch.next_obs).amax(-1)
            y = dql_target(batch.rewards, batch.terminated, self.config.gamma, q_next)
        q = pick(self.q(batch.obs), batch.actions)
        loss = td_loss(q, y, self.config.huber)
        self._step(self.q_opt, loss)
        self._after_update()
        return {"loss": loss.detach(), "td_loss": loss.detach(), "q_mean": q.detach().mean(-1)}
