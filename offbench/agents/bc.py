"""BC: behaviour cloning, the imitation floor every offline method should beat.

    L(theta) = -E_D[ log softmax(logits_theta(s))[a] ]

Pomerleau, "ALVINN", NIPS 1988; the standard baseline of D4RL (Fu et al., 2020).
The network outputs policy logits, not action values: BC has ``logits`` and no
``q_values`` (its spec says ``has_q_values=False``), and acts by the most likely action.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from offbench.agents.base import AgentConfig, Batch, NetAgent, cross_entropy


class BC(NetAgent):
    """Cross-entropy on the dataset's actions; acts by the most likely action."""

    Config = AgentConfig
    stackable = True  # dim=-1 reductions only: stacked seeds train as one model
    uses_target = False
    # The policy net keeps NetAgent's attribute name ``q``, so checkpoint keys stay stable.

    def update(self, batch: Batch) -> dict[str, Tensor]:
        logits = self.q(batch.obs)
        loss = cross_entropy(logits, batch.actions)
        self.step(self.q_opt, loss)
        self.after_update()
        accuracy = (logits.detach().argmax(-1) == batch.actions).float().mean(-1)
        return {"loss": loss.detach(), "bc_loss": loss.detach(), "accuracy": accuracy}

    @torch.no_grad()
    def logits(self, obs: Tensor | np.ndarray) -> Tensor:
        """Unnormalized log pi(. | s): (N, A), or (S, N, A) when stacked."""
        return self._outputs(obs)
