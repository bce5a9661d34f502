"""The agent interface (one Protocol), the shared config, batches and the shared agent core.

A new method implements :class:`Agent` in one file: a ``Config`` dataclass (subclass
:class:`AgentConfig` to inherit the shared names and their checks), a constructor
``Agent(config, obs_dim, num_actions[, stack_size])``, ``update``, ``act``,
``state_dict`` / ``load_state_dict`` and, optionally, ``q_values`` and ``pretrain``.
Nothing else in offbench needs to change: ``offbench eval --algo mypkg.mod:MyAgent``
loads it. A Q-learning method is shortest as a :class:`QAgent` subclass: it inherits the
TD update, stacked seeds, checkpoints and the shared options, and writes only its
``target`` (Double DQN is one method). Observations always arrive as flat float32 rows;
only an agent configured with ``encoder=conv`` is also built with ``obs_shape=`` (the
image's (H, W, C)), so other agents never see the keyword.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from offbench.agents.config import (
    TARGET_OPTIONS,
    AgentConfig,
    check_encoder,
    option,  # noqa: F401  (re-exported)
)
from offbench.agents.nets import (
    adam,
    encoder_net,
    frozen_copy,
    hard_update,
    mlp,
    polyak_update,
)
from offbench.errors import DamagedDataError


class Batch(NamedTuple):
    """A minibatch of transitions; ``terminated`` is float 0/1 (truncations bootstrap)."""

    obs: Tensor  # (B, obs_dim) float32
    actions: Tensor  # (B,) int64
    rewards: Tensor  # (B,) float32
    next_obs: Tensor  # (B, obs_dim) float32
    terminated: Tensor  # (B,) float32


@dataclass
class Transitions:
    """A whole dataset as tensors on the training device, sampled without per-item Python."""

    obs: Tensor
    actions: Tensor
    rewards: Tensor
    next_obs: Tensor
    terminated: Tensor

    @classmethod
    def from_dataset(cls, dataset, device: str | torch.device = "cpu") -> Transitions:
        """Flatten observations and move a :class:`~offbench.data.dataset.Dataset` to ``device``.

        Observations travel in their native dtype (a uint8 image is a quarter of the bytes)
        and become float32 on the device, as they are: no /255, since MiniGrid's symbolic
        image holds small integer codes, not pixel intensities. Float data is unchanged.
        """
        n = len(dataset)

        def t(x, dtype):
            return torch.as_tensor(np.asarray(x), dtype=dtype, device=device)

        def obs(x):
            return torch.as_tensor(np.asarray(x).reshape(n, -1), device=device).to(torch.float32)

        return cls(
            obs=obs(dataset.observations),
            actions=t(dataset.actions, torch.int64),
            rewards=t(dataset.rewards, torch.float32),
            next_obs=obs(dataset.next_observations),
            terminated=t(dataset.terminations, torch.float32),
        )

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    def sample(self, batch_size: int, generator: torch.Generator | list[torch.Generator]) -> Batch:
        """Uniform minibatch: one ``randint`` and one ``index_select`` per field.

        With a list of S generators (one per seed of a stacked agent) the fields get a
        leading seed dim, ``(S, B, ...)``, and row i is exactly what generator i alone draws.
        """
        device = self.actions.device
        if isinstance(generator, list | tuple):
            idx = torch.stack([torch.randint(len(self), (batch_size,), generator=g,
                                             device=device) for g in generator])
        else:
            idx = torch.randint(len(self), (batch_size,), generator=generator, device=device)
        # index_select, not x[idx]: the same rows, but advanced indexing's setup costs
        # ~2x the gather itself at this size (sampling was 5% of a 2x256 DQN update).
        fields = (self.obs, self.actions, self.rewards, self.next_obs, self.terminated)
        if idx.dim() == 1:
            return Batch(*[x.index_select(0, idx) for x in fields])
        flat = idx.reshape(-1)
        return Batch(*[x.index_select(0, flat).reshape(*idx.shape, *x.shape[1:]) for x in fields])


@runtime_checkable
class Agent(Protocol):
    """What the train loop, evaluation and checkpoints need from an agent.

    ``update`` returns detached 0-d tensors (or floats); the loop averages them on the
    device and converts to floats once per logging interval, so an update never forces
    a host sync. The metrics include ``loss``, the objective being minimized. An agent
    may also define ``pretrain(data: Transitions, generator) -> dict`` (run once before
    the first update, e.g. DIQL's RND predictor), a ``Config`` class attribute, and
    ``q_values(obs) -> (N, A)`` when its outputs are action values (its spec then says
    ``has_q_values``; the grid-world Q error needs it).

    An agent class that sets ``stackable = True`` itself (not inherited: a subclass
    with a new ``update`` must vouch for it again) also accepts ``stack_size=S`` in its
    constructor and then trains S independent seeds at once on ``(S, B, ...)`` batches,
    returning ``(S,)`` metrics (see :mod:`offbench.agents.batched`); others are trained
    one seed at a time.
    """

    config: Any

    def update(self, batch: Batch) -> dict[str, float | Tensor]: ...

    def act(self, obs: Tensor | np.ndarray) -> Tensor: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


# Losses reduce over the last (batch) dim only: a stacked agent gets one loss per seed,
# and sums them for backward, which keeps each seed's gradient exactly its own.


def td_loss(pred: Tensor, target: Tensor, huber: bool = False) -> Tensor:
    """Mean squared TD error, or Huber as in DQN's Nature paper."""
    if huber:
        return F.smooth_l1_loss(pred, target, reduction="none").mean(-1)
    return (pred - target).pow(2).mean(-1)


def expectile_loss(u: Tensor, expectile: float) -> Tensor:
    """IQL's L2_tau(u) = |tau - 1(u < 0)| u^2, averaged (Kostrikov et al., 2022, eq. 5)."""
    weight = torch.abs(expectile - (u < 0).float())
    return (weight * u.pow(2)).mean(-1)


def cross_entropy(logits: Tensor, actions: Tensor) -> Tensor:
    """-E_D[log softmax(logits)[a_data]]: behaviour cloning's loss (BC, BCQ's imitation net)."""
    return -pick(F.log_softmax(logits, dim=-1), actions).mean(-1)


def pick(values: Tensor, actions: Tensor) -> Tensor:
    """values[..., a] for each row: Q(s, a_data) from Q(s, .)."""
    return values.gather(-1, actions.unsqueeze(-1)).squeeze(-1)


class NetAgent:
    """Shared core of the built-in agents: a main net ``q``, its target copy, Adam, acting.

    Agents (one level below :class:`NetAgent` or :class:`QAgent`, never deeper) add
    their networks in ``__init__`` (:meth:`mlp`) and write ``update`` with ``dim=-1`` reductions, so
    the same code trains one seed on ``(B, ...)`` batches or a stack of ``stack_size``
    seeds on ``(S, B, ...)``. ``update`` ends with :meth:`step` per optimizer and one
    :meth:`after_update`. Every ``nn.Module`` and optimizer attribute is saved by
    ``state_dict``. Acting is greedy on the main net's outputs.

    ``supports`` lists the shared options a class's *own* methods implement (not
    inherited, like ``stackable``): :meth:`after_update` implements the target-update
    options here, so a class that writes its own ``update`` (which must call it) or
    ``after_update`` lists the ones it honours, and any other set off its default is
    refused (:func:`offbench.agents.config.check_options`).
    """

    Config = AgentConfig
    uses_target = True
    # after_update: Polyak or periodic hard copies into q_target; __init__ and mlp: the
    # encoder of every network on s.
    supports = (*TARGET_OPTIONS, "encoder")

    def __init__(self, config: AgentConfig, obs_dim: int, num_actions: int,
                 stack_size: int | None = None,
                 obs_shape: tuple[int, ...] | None = None) -> None:
        check_encoder(config, obs_shape)
        self.config = config
        self.obs_dim = int(obs_dim)
        # The observation's own shape (an image's (H, W, C)); given when the encoder needs it.
        self.obs_shape = None if obs_shape is None else tuple(int(d) for d in obs_shape)
        self.num_actions = int(num_actions)
        self.stack_size = stack_size
        self.device = torch.device(config.device)
        self.q = self.mlp(self.num_actions, config.hidden)
        self.q_opt = adam(self.q.parameters(), config.lr, stack_size)
        if self.uses_target:
            self.q_target = frozen_copy(self.q)
            # Kept as lists: walking the modules every update is a measurable cost at 2x256.
            self._target_params = list(self.q_target.parameters())
            self._online_params = list(self.q.parameters())
        self.updates_done = 0

    def mlp(self, out_dim: int, hidden, in_dim: int | None = None) -> nn.Module:
        """A network on observations (or an MLP on ``in_dim`` inputs) on the device,
        stacked if ``stack_size``. On observations it has the config's ``encoder``: the
        MLP on the flat rows, or the conv layer first (``encoder=conv``).

        For a method's own networks (IQL's V); ``nets.adam(params, lr, self.stack_size)``
        is the matching optimizer, and both are checkpointed as attributes.
        """
        if in_dim is None:
            encoder = getattr(self.config, "encoder", "mlp")
            net = encoder_net(encoder, self.obs_shape, self.obs_dim, out_dim, hidden,
                              self.stack_size)
        else:
            net = mlp(in_dim, out_dim, hidden, self.stack_size)  # nets.mlp, the module function
        return net.to(self.device)

    def _obs(self, obs: Tensor | np.ndarray) -> Tensor:
        """Observations (any shape and dtype, e.g. uint8 N x 7x7x3) as flat float32 rows on
        the device, values as they are."""
        x = torch.as_tensor(obs, device=self.device).to(torch.float32)
        if self.stack_size is None:
            return x.reshape(x.shape[0], -1)
        return x.reshape(self.stack_size, x.shape[1], -1)  # (S, N, ...) -> (S, N, obs_dim)

    @torch.no_grad()
    def _outputs(self, obs: Tensor | np.ndarray) -> Tensor:
        """The main net on a batch of observations: (N, A), or (S, N, A) when stacked."""
        return self.q(self._obs(obs))

    @torch.no_grad()
    def act(self, obs: Tensor | np.ndarray) -> Tensor:
        """Greedy actions, the argmax of the main net: (N,) int64, or (S, N) when stacked."""
        return self._outputs(obs).argmax(dim=-1)

    def step(self, optimizer: torch.optim.Optimizer, loss: Tensor) -> None:
        """One gradient step of ``optimizer`` on ``loss`` (0-d, or one loss per stacked seed)."""
        optimizer.zero_grad(set_to_none=True)
        # A sum over seeds when stacked: seed i's gradient is its own loss's.
        (loss if loss.dim() == 0 else loss.sum()).backward()
        optimizer.step()

    def after_update(self) -> None:
        """Count the update and move Q_hat towards Q_theta (Polyak, or a periodic copy).

        Call it once at the end of every ``update``: it implements ``target_update``,
        ``tau_polyak`` and ``target_every``.
        """
        self.updates_done += 1
        if not self.uses_target:
            return
        if self.config.target_update == "polyak":
            polyak_update(self._target_params, self._online_params, self.config.tau_polyak)
        elif self.updates_done % self.config.target_every == 0:
            hard_update(self._target_params, self._online_params)

    def _parts(self) -> dict[str, Any]:
        return {
            k: v for k, v in vars(self).items() if isinstance(v, nn.Module | torch.optim.Optimizer)
        }

    def state_dict(self) -> dict[str, Any]:
        """Weights and optimizer states of every part, plus the update count."""
        state = {k: v.state_dict() for k, v in self._parts().items()}
        state["updates_done"] = self.updates_done
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; a checkpoint of another agent is refused."""
        parts = self._parts()
        expected = set(parts) | {"updates_done"}
        if set(state) != expected:
            raise DamagedDataError(
                f"checkpoint holds {sorted(set(state) - {'updates_done'})}, but "
                f"{type(self).__name__} has {sorted(parts)}: it was written by another agent"
            )
        try:
            for k, part in parts.items():
                part.load_state_dict(state[k])
        except (RuntimeError, ValueError, KeyError) as exc:
            first = str(exc).strip().splitlines()[0]
            raise DamagedDataError(
                f"checkpoint does not fit {type(self).__name__} ({first}): "
                "it was written with another network size or agent"
            ) from None
        self.updates_done = int(state["updates_done"])


class QAgent(NetAgent):
    """The base for Q-learning methods: a TD update of Q_theta towards :meth:`target`.

    ``update`` is ``y = self.target(batch)``, the TD loss of Q_theta(s, a_data) against
    y (squared, or Huber with ``huber=True``), :meth:`step` and :meth:`after_update`.
    A method that changes only the backup writes ``target`` (DQL, Double DQN); one that
    changes the loss writes ``update`` from the same parts (CQL) and lists in its own
    ``supports`` the shared options it keeps honouring. Acting is greedy on Q_theta.
    """

    supports = ("huber", *TARGET_OPTIONS)  # update's TD loss, and its after_update call

    def target(self, batch: Batch) -> Tensor:
        """The regression target y for Q_theta(s, a_data): (B,), or (S, B) when stacked.

        ``update`` calls it under ``torch.no_grad()``.
        """
        raise NotImplementedError(f"{type(self).__name__} must define target(batch)")

    def update(self, batch: Batch) -> dict[str, Tensor]:
        """One TD step on the batch: metrics ``loss`` (= ``td_loss``) and ``q_mean``."""
        with torch.no_grad():
            y = self.target(batch)
        q = pick(self.q(batch.obs), batch.actions)
        loss = td_loss(q, y, self.config.huber)
        self.step(self.q_opt, loss)
        self.after_update()
        return {"loss": loss.detach(), "td_loss": loss.detach(), "q_mean": q.detach().mean(-1)}

    @torch.no_grad()
    def q_values(self, obs: Tensor | np.ndarray) -> Tensor:
        """Q_theta(s, .) for a batch of observations: (N, A), or (S, N, A) when stacked."""
        return self._outputs(obs)
