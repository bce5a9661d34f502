"""DIQL: distance-sensitive implicit Q-learning (the paper offbench grows out of).

    L_V(phi)   = E_D[ L2_tau(Q_hat(s, a) - V_phi(s)) ]                    (as IQL)
    a_max      = argmax_a' Q_hat(s', a')
    A          = Q_hat(s', a_max) - V_phi(s')
    alpha      = minmax_batch( ||f(s', a_max) - f'(s', a_max)||_2 )  in [0, 1]   (RND)
    y          = r + gamma (1 - d) [ V_phi(s') + (1 - alpha) A ]
    L_Q(theta) = E_D[(y - Q_theta(s, a))^2]

alpha = 1 (far from the data) gives IQL's in-sample target exactly, alpha = 0 (close
to it) DQN's max target exactly. The RND predictor f is pre-trained on the dataset's
(s, a) for ``rnd_updates`` steps before Q-learning starts (Algorithm 1) and stays fixed.
"DIQL: Distance-Sensitive Implicit Q-Learning", CS285 final project (paper/DIQL.txt),
eqs. 7-11. V_phi here is the online V (the paper's eq. 8 writes a target copy of V;
IQL itself has none), stepped first as in IQL.

The ablation of the distance function (the open question of the paper's conclusion) is the
``alpha`` option: ``rnd`` (the method), ``zero`` (alpha = 0 everywhere: DQN's max target
beside a V that is learned but unused), ``one`` (alpha = 1: IQL's in-sample target), and
``random``, a random-distance control: the same RND networks and normalization, but the
predictor is never trained, so the "distance" is a fixed random function of (s', a_max)
that knows nothing of the data. It keeps what a per-sample interpolation between the two
targets does (its spread in [0, 1], its smoothness in the input) and removes only the
information about the dataset, which uniform noise would not (its mean is fixed at 0.5
and it is not a function of the input). Every mode draws the same pre-training batches,
so a seed samples the same Q-learning batches in all four: the modes compare paired.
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
    Transitions,
    expectile_loss,
    option,
    pick,
    td_loss,
)
from offbench.agents.config import MAX_LAYERS, MAX_WIDTH
from offbench.agents.nets import adam
from offbench.agents.rnd import RND, state_action_input

# Pre-training steps beyond this are a typo (the paper uses about a thousand).
MAX_PRETRAIN = 10_000_000
ALPHA_MODES = ("rnd", "zero", "one", "random")


def diql_target(
    r: Tensor, d: Tensor, gamma: float, v_next: Tensor, q_next_max: Tensor, alpha: Tensor
) -> Tensor:
    """r + gamma (1 - d) [V(s') + (1 - alpha) (Q_hat(s', a_max) - V(s'))].

    Computed as the identical alpha V + (1 - alpha) Q_hat, which is bit-exact at both
    ends (V + (Q - V) is not always Q in floating point).
    """
    return r + gamma * (1.0 - d) * (alpha * v_next + (1.0 - alpha) * q_next_max)


def minmax_normalize(x: Tensor) -> Tensor:
    """(x - min) / (max - min) over the batch (the last dim: per seed when stacked). When
    all distances are equal the batch says nothing about closeness, so alpha = 1: the
    conservative, IQL end of the target."""
    lo, hi = x.amin(-1, keepdim=True), x.amax(-1, keepdim=True)
    span = hi - lo
    return torch.where(span > 0, (x - lo) / span.clamp_min(1e-30), torch.ones_like(x))


@dataclass
class DIQLConfig(AgentConfig):
    expectile: float = option(0.7, "expectile tau of the V regression (IQL paper: 0.7)",
                              lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    rnd_updates: int = option(1000, "RND predictor pre-training steps on the dataset's (s, a)",
                              lo=0, hi=MAX_PRETRAIN)
    rnd_hidden: tuple[int, ...] = option(
        (128, 128), "RND networks' hidden widths (smaller than Q's: it only ranks distances)",
        lo=1, hi=MAX_WIDTH, max_len=MAX_LAYERS,
    )
    rnd_out: int = option(32, "RND embedding size", lo=1, hi=MAX_WIDTH)
    rnd_lr: float = option(1e-3, "Adam learning rate of the RND predictor", lo=0.0)
    alpha_norm: str = option(
        "batch",
        "alpha scaling: batch min-max (the paper), or the min/max distance over the dataset's "
        "own (s, a) after pre-training, clipped to [0, 1]",
        ("batch", "dataset"),
    )
    rnd_cond: str = option("concat", "RND conditioning on the action: concat(s, onehot(a))",
                           ("concat",))
    alpha: str = option(
        "rnd",
        "the distance ablation: rnd (the method), zero (DQN's max target), one (IQL's "
        "in-sample target), random (an untrained RND predictor: a random distance)",
        ALPHA_MODES,
    )


class DIQL(QAgent):
    """IQL's V, a target that trusts Q_hat's max action as far as RND says it is in-data.

    Its own ``update`` computes the target from the one target-net pass over s and s'
    that V's loss shares; ``target`` computes it alone.
    """

    Config = DIQLConfig
    stackable = True  # dim=-1 reductions only: stacked seeds train as one model
    # Its own update keeps td_loss and after_update; its own __init__ builds V with mlp.
    supports = ("huber", *TARGET_OPTIONS, "encoder")

    def __init__(self, config: DIQLConfig, obs_dim: int, num_actions: int,
                 stack_size: int | None = None,
                 obs_shape: tuple[int, ...] | None = None) -> None:
        super().__init__(config, obs_dim, num_actions, stack_size, obs_shape)
        self.v = self.mlp(1, config.hidden)
        self.v_opt = adam(self.v.parameters(), config.lr, stack_size)
        # RND stays an MLP on the flat row concat(s, onehot(a)) whatever the encoder: it
        # only ranks distances to the dataset, and its normalizer standardizes each input
        # (each pixel of an image), which a flat input keeps exact.
        self.rnd = RND(self.obs_dim + self.num_actions, config.rnd_hidden, config.rnd_out,
                       stack_size)
        self.rnd.to(self.device)
        per_seed = () if stack_size is None else (stack_size,)
        self.rnd.register_buffer("alpha_lo", torch.zeros(per_seed, device=self.device))
        self.rnd.register_buffer("alpha_hi", torch.ones(per_seed, device=self.device))
        self.rnd_opt = adam(self.rnd.predictor.parameters(), config.rnd_lr, stack_size)

    def pretrain(self, data: Transitions, generator: torch.Generator) -> dict[str, float]:
        """Algorithm 1, step 1: fit the RND predictor to the dataset's (s, a) pairs."""
        cfg = self.config
        # Standardize the state part only; the one-hot action part stays 0/1.
        obs_std = data.obs.std(0) if len(data) > 1 else torch.ones_like(data.obs[0])
        pad = torch.zeros(self.num_actions, device=data.obs.device)
        self.rnd.set_normalizer(torch.cat([data.obs.mean(0), pad]), torch.cat([obs_std, pad + 1]))
        loss = torch.zeros(() if self.stack_size is None else (self.stack_size,))
        for i in range(cfg.rnd_updates):
            b = data.sample(cfg.batch_size, generator)  # every mode: the same batch stream
            if cfg.alpha == "rnd":
                loss = self.rnd.loss(state_action_input(b.obs, b.actions, self.num_actions))
                self.step(self.rnd_opt, loss)
            elif i == cfg.rnd_updates - 1:  # the controls' predictor stays untrained
                with torch.no_grad():
                    loss = self.rnd.loss(state_action_input(b.obs, b.actions,
                                                            self.num_actions))
        if cfg.alpha_norm == "dataset":
            with torch.no_grad():
                dist = torch.cat([
                    self.rnd(self._seeded(state_action_input(
                        data.obs[i:i + 65536], data.actions[i:i + 65536], self.num_actions)))
                    for i in range(0, len(data), 65536)
                ], dim=-1)
            self.rnd.alpha_lo.copy_(dist.amin(-1))
            self.rnd.alpha_hi.copy_(dist.amax(-1))
        return {"rnd_loss": loss.detach()}

    def _seeded(self, x: Tensor) -> Tensor:
        """The same dataset rows for every seed of a stacked agent: (N, d) -> (S, N, d)."""
        return x if self.stack_size is None else x.expand(self.stack_size, *x.shape)

    def alpha(self, next_obs: Tensor, a_max: Tensor) -> tuple[Tensor, Tensor]:
        """(alpha in [0, 1], raw RND distance) of (s', a_max)."""
        dist = self.rnd(state_action_input(next_obs, a_max, self.num_actions))
        if self.config.alpha in ("zero", "one"):
            return torch.full_like(dist, float(self.config.alpha == "one")), dist
        if self.config.alpha_norm == "batch":
            return minmax_normalize(dist), dist
        lo, hi = self.rnd.alpha_lo.unsqueeze(-1), self.rnd.alpha_hi.unsqueeze(-1)
        return ((dist - lo) / (hi - lo).clamp_min(1e-30)).clamp(0.0, 1.0), dist

    def target(self, batch: Batch) -> Tensor:
        """The regression target y on its own (``update`` shares Q_hat's pass with V's
        loss instead): what the ablation tests compare with DQL's and IQL's targets."""
        with torch.no_grad():
            return self._target(batch, self.q_target(batch.next_obs))[0]

    def _target(self, batch: Batch, q_hat_next: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(y, alpha, RND distance) from Q_hat(s', .) and the current V."""
        q_next_max, a_max = q_hat_next.max(dim=-1)
        v_next = self.v(batch.next_obs).squeeze(-1)
        alpha, dist = self.alpha(batch.next_obs, a_max)
        y = diql_target(batch.rewards, batch.terminated, self.config.gamma, v_next, q_next_max,
                        alpha)
        return y, alpha, dist

    def update(self, batch: Batch) -> dict[str, Tensor]:
        cfg = self.config
        with torch.no_grad():  # one target pass over s and s' together
            q_hat_both = self.q_target(torch.cat([batch.obs, batch.next_obs], dim=-2))
            q_hat_s, q_hat_next = q_hat_both.split(batch.obs.shape[-2], dim=-2)
            q_hat = pick(q_hat_s, batch.actions)
        v = self.v(batch.obs).squeeze(-1)
        v_loss = expectile_loss(q_hat - v, cfg.expectile)
        self.step(self.v_opt, v_loss)

        with torch.no_grad():
            y, alpha, dist = self._target(batch, q_hat_next)
        q = pick(self.q(batch.obs), batch.actions)
        q_loss = td_loss(q, y, cfg.huber)
        self.step(self.q_opt, q_loss)
        self.after_update()
        return {
            "loss": v_loss.detach() + q_loss.detach(), "v_loss": v_loss.detach(),
            "td_loss": q_loss.detach(), "q_mean": q.detach().mean(-1),
            "alpha_mean": alpha.mean(-1), "rnd_dist": dist.mean(-1),
        }
