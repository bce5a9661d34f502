"""Agents by name: algorithm specs (:mod:`offbench.agents.registry`), configs, the interface.

Every algorithm, built in or not, is an :class:`AlgoSpec` found by :func:`spec`: its
``"module:Class"`` entry point is imported only when used. External packages add
methods with :func:`register`, through the ``offbench.algos`` entry-point group
(``mymethod = "mypkg.agent:MyAgent"`` in their pyproject.toml), or are named directly
as ``--algo mypkg.agent:MyAgent``. A Q-learning method subclasses :class:`QAgent` and
writes its ``target`` (and ``update``, for a new loss); see :mod:`offbench.agents.base`.
"""

from __future__ import annotations

from offbench.agents.base import Agent, Batch, NetAgent, QAgent, Transitions
from offbench.agents.config import (
    AgentConfig,
    config_class,
    config_options,
    make_config,
    recorded_config,
)
from offbench.agents.registry import (
    AlgoSpec,
    algo_names,
    algo_origin,
    builtin_names,
    display_order,
    get_algo,
    is_registered,
    register,
    spec,
)

__all__ = ["ALGOS", "Agent", "AgentConfig", "AlgoSpec", "Batch", "NetAgent", "QAgent",
           "Transitions", "algo_names", "algo_origin", "builtin_names", "config_class",
           "config_options", "display_order", "get_algo", "is_registered",
           "make_config", "recorded_config", "register", "spec"]

# The built-in algorithms' names and entry points, read off their specs (for help texts).
ALGOS: dict[str, str] = {name: spec(name).entry_point for name in builtin_names()}

