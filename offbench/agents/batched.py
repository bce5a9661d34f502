"""Many seeds of one agent as one stacked model, and back to one state per seed.

A stackable agent built with ``stack_size=S`` holds ``(S, ...)``-stacked weights and
optimizer moments. :func:`stacked_agent` initializes it so that slice i equals the agent
seed i would get alone (each built under ``torch.manual_seed(seed_i)``), and
:func:`split_state` / :func:`stack_states` convert between the stacked state and the
per-seed states a one-seed agent reads: run directories and checkpoints stay one per
seed, and a seed can be resumed in any stack.

The train loop only ever sees a stack: one seed of a stackable agent is a stack of one,
and an agent that cannot stack is wrapped (:class:`StackOfOne`).

A seed's numbers never depend on the stack it is in (1, 2, 4 or 5 seeds give the same
bits): the shared nets avoid the two CPU kernels that would break it (fused Adam's
vector-lane tails and one-column ``bmm``; see :class:`offbench.agents.nets.FusedAdam`
and :class:`offbench.agents.nets.StackedLinear`).

A tensor is per seed when it has one more dim than the same entry of a one-seed agent's
state; otherwise (step counters, dataset normalizers, hyperparameters) it is shared.
Entries the template lacks (optimizer moments before the first step) are per seed unless
0-d (Adam's step count).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from offbench.agents.base import QAgent
from offbench.agents.config import check_encoder, check_options, needs_obs_shape
from offbench.agents.registry import check_constructor, own_stackable
from offbench.errors import InvalidInputError


def stackable(agent_cls: type) -> bool:
    """Whether ``agent_cls(config, obs_dim, num_actions, stack_size=S)`` is supported.

    The algorithm spec's rule: only a class's own ``stackable = True`` counts, since a
    subclass that rewrites ``update`` may reduce over the wrong dim.
    """
    return own_stackable(agent_cls)


def _get(ref: Any, key: Any) -> Any:
    try:
        return ref[key]
    except (KeyError, IndexError, TypeError):
        return None


def _map(batched: Any, single: Any, fn) -> Any:
    """Walk a stacked state and a one-seed template of the same structure together."""
    if isinstance(batched, Tensor):
        return fn(batched, single)
    if isinstance(batched, dict):
        return {k: _map(v, _get(single, k), fn) for k, v in batched.items()}
    if isinstance(batched, list | tuple):
        return type(batched)(_map(b, _get(single, j), fn) for j, b in enumerate(batched))
    return batched


def split_state(state: dict[str, Any], template: dict[str, Any], stack_size: int
                ) -> list[dict[str, Any]]:
    """A stacked agent's ``state_dict`` as one state per seed (each loadable alone)."""
    def part(i: int):
        def fn(b: Tensor, s: Tensor | None) -> Tensor:
            per_seed = b.dim() > 0 if s is None else b.dim() == s.dim() + 1
            return b[i].clone() if per_seed else b.clone()
        return _map(state, template, fn)

    return [part(i) for i in range(stack_size)]


def stack_states(states: list[dict[str, Any]], template_stacked: dict[str, Any]
                 ) -> dict[str, Any]:
    """Per-seed states (same structure) as the state of a stacked agent."""
    def walk(items: list[Any], ref: Any) -> Any:
        first = items[0]
        if isinstance(first, Tensor):
            per_seed = first.dim() > 0 if ref is None else ref.dim() == first.dim() + 1
            return torch.stack(items) if per_seed else first
        if isinstance(first, dict):
            return {k: walk([x[k] for x in items], _get(ref, k)) for k in first}
        if isinstance(first, list | tuple):
            return type(first)(walk([x[j] for x in items], _get(ref, j))
                               for j in range(len(first)))
        return first

    return walk(states, template_stacked)


class StackOfOne:
    """A one-seed agent seen through the stacked interface: a leading seed dim of 1."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self.config = agent.config
        if callable(getattr(agent, "pretrain", None)):
            self.pretrain = lambda data, generators: agent.pretrain(data, generators[0])
        if callable(getattr(agent, "q_values", None)):
            self.q_values = lambda obs: torch.as_tensor(agent.q_values(obs[0])).unsqueeze(0)

    def update(self, batch) -> dict[str, Any]:
        metrics = self.agent.update(type(batch)(*[x[0] for x in batch]))
        return {k: torch.as_tensor(v).reshape(1) for k, v in metrics.items()}

    def act(self, obs) -> Tensor:
        return torch.as_tensor(self.agent.act(obs[0])).unsqueeze(0)

    def state_dict(self) -> dict[str, Any]:
        return self.agent.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state)


class Stack:
    """The stacked agent the loop trains, with the per-seed states it checkpoints."""

    def __init__(self, agent: Any, template: dict[str, Any] | None, size: int) -> None:
        self.agent, self.template, self.size = agent, template, size

    def seed_states(self) -> list[dict[str, Any]]:
        if self.template is None:
            return [self.agent.state_dict()]
        return split_state(self.agent.state_dict(), self.template, self.size)

    def load_seed_states(self, states: list[dict[str, Any]]) -> None:
        if self.template is None:
            self.agent.load_state_dict(states[0])
        else:
            self.agent.load_state_dict(stack_states(states, self.agent.state_dict()))


def _check_target(agent_cls: type) -> None:
    """A QAgent subclass that keeps QAgent's update must say what it regresses towards."""
    if (isinstance(agent_cls, type) and issubclass(agent_cls, QAgent)
            and agent_cls.update is QAgent.update and agent_cls.target is QAgent.target):
        raise InvalidInputError(
            f"{agent_cls.__name__} keeps QAgent's update but defines no target(batch): "
            "write target (DQL's is max_a' Q_hat(s', a')) or an update of its own")


def stacked_agent(agent_cls: type, configs: list[Any], obs_dim: int, num_actions: int,
                  obs_shape: tuple[int, ...] | None = None) -> Stack:
    """An agent training ``len(configs)`` seeds at once, seed i initialized exactly as alone.

    ``configs`` differ only in ``seed``; the stacked agent keeps the first as its config.
    An agent that cannot stack trains one seed, wrapped as a stack of one. A constructor
    offbench cannot call, or a shared option the agent would ignore, is one line.
    ``obs_shape`` (the observation's own shape) is passed on only when the config's
    encoder needs it (:func:`~offbench.agents.config.needs_obs_shape`).
    """
    check_constructor(agent_cls, stacked=stackable(agent_cls))
    check_options(agent_cls, configs[0])
    _check_target(agent_cls)
    check_encoder(configs[0], obs_shape)
    shape = {"obs_shape": tuple(obs_shape)} if needs_obs_shape(configs[0]) else {}
    if not stackable(agent_cls):
        if len(configs) != 1:
            raise ValueError(f"{agent_cls.__name__} cannot stack {len(configs)} seeds")
        torch.manual_seed(configs[0].seed)
        return Stack(StackOfOne(agent_cls(configs[0], obs_dim, num_actions, **shape)), None, 1)
    singles = []
    for cfg in configs:
        torch.manual_seed(cfg.seed)
        singles.append(agent_cls(cfg, obs_dim, num_actions, **shape).state_dict())
    agent = agent_cls(configs[0], obs_dim, num_actions, stack_size=len(configs), **shape)
    agent.load_state_dict(stack_states(singles, agent.state_dict()))
    return Stack(agent, singles[0], len(configs))
