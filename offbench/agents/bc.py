"""BC: behaviour cloning, the imitation floor every offline method should beat.

    L(theta) = -E_D[ log softmax(logits_theta(s))[a] ]

Pomerleau, "ALVINN", NIPS 1988; the standard baseline of D4RL (Fu et al., 2020).
``q_values`` returns the policy's logits (not values) so greedy acting is shared.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor

from offbench.agents.base import AgentConfig, Batch, QAgent, pick


class BC(QAgent):
    """Cross-entropy on the dataset's actions; acts by the most likely action."""

    Config = AgentConfig
    batchable = True  # dim=-1 reductions only: stacked seeds train as one model
    uses_target = False

    def update(self, batch: Batch) -> dict[str, Tensor]:
        logits = self.q(batch.obs)
        loss = -pick(F.log_softmax(logits, dim=-1), batch.actions).mean(-1)  # cross-entropy
        self._step(self.q_opt, loss)
        self._after_update()
        accuracy = (logits.detach().argmax(-1) == batch.actions).float().mean(-1)
        return {"loss": loss.detach(), "bc_loss": loss.detach(), "accuracy": accuracy}
