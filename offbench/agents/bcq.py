"""BCQ: discrete batch-constrained deep Q-learning.

    G_w(a | s)  = softmax(logits_w(s))_a                      (the imitation network)
    allowed(s)  = { a : G_w(a | s) / max_a~ G_w(a~ | s) > threshold }
    a'          = argmax_{a in allowed(s')} Q_theta(s', a)
    y           = r + gamma (1 - d) Q_hat(s', a')
    L(theta)    = E_D[ huber(y - Q_theta(s, a)) ]             (squared with ``huber=false``)
    L(w)        = -E_D[ log G_w(a | s) ] + logit_reg * E_D[ mean_a logits_w(s)_a^2 ]
    pi(s)       = argmax_{a in allowed(s)} Q_theta(s, a)

Fujimoto, Conti, Ghavamzadeh & Pineau, "Benchmarking Batch Deep Reinforcement Learning
Algorithms", NeurIPS 2019 Deep RL workshop (arXiv:1910.01708): the discrete version of
Fujimoto, Meger & Precup's BCQ (ICML 2019). Q only ever bootstraps from, and acts with,
actions the data's behaviour takes often enough at that state; ``threshold=0`` allows
every action (Double DQN), a threshold near 1 only the most likely one (behaviour
cloning that breaks ties by Q). As in the authors' code: threshold 0.3, a Huber TD loss,
a 1e-2 penalty on the imitation logits, and G an MLP of its own beside Q (their
fully-connected version; d3rlpy's ``DiscreteBCQ`` shares Q's hidden layers by default).
G is the one being trained (no target copy), read without gradient in the target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from offbench.agents.base import (
    TARGET_OPTIONS,
    AgentConfig,
    Batch,
    QAgent,
    cross_entropy,
    option,
    pick,
    td_loss,
)
from offbench.agents.dql import dql_target
from offbench.agents.nets import adam


def allowed_actions(logits: Tensor, threshold: float) -> Tensor:
    """The actions G keeps, G(a | s) / max G(. | s) > threshold, as a bool mask (..., A).

    Compared in log space, logit_a - max logit > log(threshold): softmax's normalizer
    cancels in the ratio, so no probabilities are formed (none underflow). The most
    likely action is always kept (0 > log(threshold) for threshold < 1).
    """
    if threshold <= 0.0:
        return torch.ones_like(logits, dtype=torch.bool)
    return logits - logits.amax(-1, keepdim=True) > math.log(threshold)


def constrained_argmax(q: Tensor, logits: Tensor, threshold: float) -> Tensor:
    """argmax of ``q`` over the allowed actions only: (..., A) -> (...) int64."""
    return q.masked_fill(~allowed_actions(logits, threshold), float("-inf")).argmax(-1)


@dataclass
class BCQConfig(AgentConfig):
    # The shared option with BCQ's own default: the paper's and d3rlpy's TD loss is Huber.
    huber: bool = option(True, "Huber (smooth L1) TD loss instead of squared error "
                         "(BCQ's own default: Huber, as in its paper and in d3rlpy)")
    threshold: float = option(
        0.3, "keep actions with G(a|s) / max G(.|s) above this (BCQ paper: 0.3; 0 keeps all)",
        lo=0.0, hi=1.0, hi_open=True)
    logit_reg: float = option(
        0.01, "weight of the mean squared imitation logit (BCQ authors' code: 1e-2; "
        "d3rlpy's beta: 0.5)", lo=0.0)


class BCQ(QAgent):
    """Double-DQN-style TD learning restricted to the actions an imitation net allows."""

    Config = BCQConfig
    stackable = True  # dim=-1 reductions only: stacked seeds train as one model
    # Its own update keeps td_loss and after_update; its own __init__ builds G with mlp.
    supports = ("huber", *TARGET_OPTIONS, "encoder")

    def __init__(self, config: BCQConfig, obs_dim: int, num_actions: int,
                 stack_size: int | None = None,
                 obs_shape: tuple[int, ...] | None = None) -> None:
        super().__init__(config, obs_dim, num_actions, stack_size, obs_shape)
        self.imitation = self.mlp(self.num_actions, config.hidden)  # logits of G(. | s)
        self.imitation_opt = adam(self.imitation.parameters(), config.lr, stack_size)

    def target(self, batch: Batch) -> Tensor:
        """The online Q picks among G's allowed actions at s', the target net values it."""
        a_next = constrained_argmax(self.q(batch.next_obs), self.imitation(batch.next_obs),
                                    self.config.threshold)
        q_next = pick(self.q_target(batch.next_obs), a_next)
        return dql_target(batch.rewards, batch.terminated, self.config.gamma, q_next)

    def update(self, batch: Batch) -> dict[str, Tensor]:
        cfg = self.config
        with torch.no_grad():
            y = self.target(batch)  # from G before its step, as one joint step would
        q = pick(self.q(batch.obs), batch.actions)
        td = td_loss(q, y, cfg.huber)
        self.step(self.q_opt, td)

        # Q's loss never reads G with gradient and G's never reads Q: two steps, the
        # same as one Adam over both nets on the summed loss.
        logits = self.imitation(batch.obs)
        imitation = cross_entropy(logits, batch.actions)
        # Mean over actions, then over the batch: per seed when stacked.
        g_loss = imitation + cfg.logit_reg * logits.pow(2).mean(-1).mean(-1)
        self.step(self.imitation_opt, g_loss)
        self.after_update()
        allowed = allowed_actions(logits.detach(), cfg.threshold).float().mean(-1).mean(-1)
        return {
            "loss": td.detach() + g_loss.detach(), "td_loss": td.detach(),
            "imitation_loss": imitation.detach(), "q_mean": q.detach().mean(-1),
            "allowed_frac": allowed,
        }

    @torch.no_grad()
    def act(self, obs: Tensor | np.ndarray) -> Tensor:
        """argmax of Q over the actions G allows at each state."""
        x = self._obs(obs)
        return constrained_argmax(self.q(x), self.imitation(x), self.config.threshold)
