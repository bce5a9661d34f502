"""DQL: offline DQN, the unconstrained baseline.

    y = r + gamma (1 - d) max_a' Q_hat(s', a')
    L(theta) = E_D[(y - Q_theta(s, a))^2]        (Huber with ``huber=True``)

Mnih et al., "Human-level control through deep reinforcement learning", Nature 2015,
trained here on a fixed dataset with no environment interaction. The update (TD loss,
step, target-net update) is :class:`~offbench.agents.base.QAgent`'s; DQN is its target.
"""

from __future__ import annotations

from torch import Tensor

from offbench.agents.base import AgentConfig, Batch, QAgent


def dql_target(r: Tensor, d: Tensor, gamma: float, q_next_max: Tensor) -> Tensor:
    """r + gamma (1 - d) max_a' Q_hat(s', a')."""
    return r + gamma * (1.0 - d) * q_next_max


class DQL(QAgent):
    """Offline DQN with a target network."""

    Config = AgentConfig
    stackable = True  # dim=-1 reductions only: stacked seeds train as one model

    def target(self, batch: Batch) -> Tensor:
        """DQN's backup: the max of the target net over next actions."""
        q_next = self.q_target(batch.next_obs).amax(-1)
        return dql_target(batch.rewards, batch.terminated, self.config.gamma, q_next)
