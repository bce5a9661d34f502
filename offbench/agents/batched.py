"""Many seeds of one agent as one stacked model, and back to one state per seed.

A batchable agent built with ``num_seeds=S`` holds ``(S, ...)``-stacked weights and
optimizer moments. :func:`stacked_agent` initializes it so that slice i equals the agent
seed i would get alone (each built under ``torch.manual_seed(seed_i)``), and
:func:`split_state` / :func:`stack_states` convert between the stacked state and the
per-seed states a one-seed agent reads: run directories and checkpoints stay one per
seed, and a seed can be resumed batched or alone.

A tensor is per seed when it has one more dim than the same entry of a one-seed agent's
state; otherwise (step counters, dataset normalizers, hyperparameters) it is shared.
Entries the template lacks (optimizer moments before the first step) are per seed unless
0-d (Adam's step count).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor


def is_batchable(agent_cls: type) -> bool:
    """Whether ``agent_cls(config, obs_dim, num_actions, num_seeds=S)`` is supported.

    Only a class's own ``batchable = True`` counts: a subclass that rewrites ``update``
    may reduce over the wrong dim, so inheriting the promise would be unsafe.
    """
    return bool(vars(agent_cls).get("batchable", False))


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


def split_state(state: dict[str, Any], template: dict[str, Any], num_seeds: int
                ) -> list[dict[str, Any]]:
    """A stacked agent's ``state_dict`` as one state per seed (each loadable alone)."""
    def part(i: int):
        def fn(b: Tensor, s: Tensor | None) -> Tensor:
            per_seed = b.dim() > 0 if s is None else b.dim() == s.dim() + 1
            return b[i].clone() if per_seed else b.clone()
        return _map(state, template, fn)

    return [part(i) for i in range(num_seeds)]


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


def stacked_agent(agent_cls: type, configs: list[Any], obs_dim: int, num_actions: int
                  ) -> tuple[Any, dict[str, Any]]:
    """An agent training ``len(configs)`` seeds at once, seed i initialized exactly as alone.

    Returns the agent and a one-seed state (the template :func:`split_state` needs).
    ``configs`` differ only in ``seed``; the stacked agent keeps the first as its config.
    """
    singles = []
    for cfg in configs:
        torch.manual_seed(cfg.seed)
        singles.append(agent_cls(cfg, obs_dim, num_actions).state_dict())
    agent = agent_cls(configs[0], obs_dim, num_actions, num_seeds=len(configs))
    agent.load_state_dict(stack_states(singles, agent.state_dict()))
    return agent, singles[0]
