"""IQL: implicit Q-learning, in-sample value backups through an expectile of Q.

    L_V(phi)   = E_D[ L2_tau(Q_hat(s, a) - V_phi(s)) ],   L2_tau(u) = |tau - 1(u < 0)| u^2
    y          = r + gamma (1 - d) V_phi(s')
    L_Q(theta) = E_D[(y - Q_theta(s, a))^2]

Policy extraction (``policy=awr``, the default), advantage-weighted regression:
    L_pi = -E_D[ min(exp(beta (Q_hat(s, a) - V_phi(s))), clip) log pi(a | s) ]
    acts by argmax_a pi(a | s)

Kostrikov, Nair & Levine, "Offline Reinforcement Learning with Implicit Q-Learning",
ICLR 2022. As in their code, V is stepped first and the Q target uses the updated V.
AWR is the published extraction and keeps IQL in-sample: pi is fitted to the data's
actions only, so it never acts on Q at an action the data lacks. ``policy=greedy`` acts
by argmax_a Q(s, a) over all actions instead: the earlier default, and what a run
recorded without a ``policy`` field did.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from offbench.agents.base import (
    TARGET_OPTIONS,
    AgentConfig,
    Batch,
    QAgent,
    expectile_loss,
    option,
    pick,
    td_loss,
)
from offbench.agents.nets import adam


def iql_target(r: Tensor, d: Tensor, gamma: float, v_next: Tensor) -> Tensor:
    """r + gamma (1 - d) V(s')."""
    return r + gamma * (1.0 - d) * v_next


@dataclass
class IQLConfig(AgentConfig):
    expectile: float = option(0.7, "expectile tau of the V regression (IQL paper: 0.7)",
                              lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    # AWR since issue 29 (the published, in-sample extraction); runs recorded without the
    # field acted greedily, so a config that lacks it reads as greedy.
    policy: str = option(
        "awr", "act with the advantage-weighted policy head (IQL paper), or greedily on Q",
        ("awr", "greedy"), absent="greedy",
    )
    awr_beta: float = option(3.0, "inverse temperature beta of AWR weights (IQL paper: 3.0)",
                             lo=0.0)
    awr_clip: float = option(100.0, "upper clip of the AWR weights (IQL code: 100)", lo=0.0,
                             lo_open=True)


class IQL(QAgent):
    """Expectile V, Q backed up from V; AWR policy extraction (or greedy on Q)."""

    Config = IQLConfig
    stackable = True  # dim=-1 reductions only: stacked seeds train as one model
    # Its own update keeps td_loss and after_update; its own __init__ builds V with mlp.
    supports = ("huber", *TARGET_OPTIONS, "encoder")

    def __init__(self, config: IQLConfig, obs_dim: int, num_actions: int,
                 stack_size: int | None = None,
                 obs_shape: tuple[int, ...] | None = None) -> None:
        super().__init__(config, obs_dim, num_actions, stack_size, obs_shape)
        self.v = self.mlp(1, config.hidden)
        self.v_opt = adam(self.v.parameters(), config.lr, stack_size)
        if config.policy == "awr":
            self.pi = self.mlp(self.num_actions, config.hidden)
            self.pi_opt = adam(self.pi.parameters(), config.lr, stack_size)

    def target(self, batch: Batch) -> Tensor:
        """IQL's in-sample backup through V(s')."""
        return iql_target(batch.rewards, batch.terminated, self.config.gamma,
                          self.v(batch.next_obs).squeeze(-1))

    def update(self, batch: Batch) -> dict[str, Tensor]:
        cfg = self.config
        with torch.no_grad():
            q_hat = pick(self.q_target(batch.obs), batch.actions)
        v = self.v(batch.obs).squeeze(-1)
        v_loss = expectile_loss(q_hat - v, cfg.expectile)
        self.step(self.v_opt, v_loss)

        with torch.no_grad():
            y = self.target(batch)  # from the V just stepped, as in IQL's code
        q = pick(self.q(batch.obs), batch.actions)
        q_loss = td_loss(q, y, cfg.huber)
        self.step(self.q_opt, q_loss)

        metrics = {
            "v_loss": v_loss.detach(), "td_loss": q_loss.detach(), "q_mean": q.detach().mean(-1)
        }
        loss = v_loss.detach() + q_loss.detach()
        if cfg.policy == "awr":
            weights = torch.exp(cfg.awr_beta * (q_hat - v.detach())).clamp(max=cfg.awr_clip)
            logp = pick(F.log_softmax(self.pi(batch.obs), dim=-1), batch.actions)
            pi_loss = -(weights * logp).mean(-1)
            self.step(self.pi_opt, pi_loss)
            metrics["pi_loss"] = pi_loss.detach()
            loss = loss + pi_loss.detach()
        self.after_update()
        metrics["loss"] = loss
        return metrics

    @torch.no_grad()
    def act(self, obs) -> Tensor:
        """argmax of the policy head (``policy=awr``), or of Q (``policy=greedy``)."""
        if self.config.policy == "awr":
            return self.pi(self._obs(obs)).argmax(dim=-1)
        return self.q_values(obs).argmax(dim=-1)
