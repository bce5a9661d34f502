"""Agents by name: the built-in registry, ``module:Class`` paths and the entry-point group.

``ALGOS`` maps a name to a Gymnasium-style ``"module:attr"`` entry point, imported only
when used. External packages add methods through the ``offbench.algos`` entry-point
group (``mymethod = "mypkg.agent:MyAgent"`` in their pyproject.toml) or are named
directly as ``--algo mypkg.agent:MyAgent``.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from offbench.agents.config import AgentConfig, config_class, config_options, make_config
from offbench.errors import OffbenchError, did_you_mean

__all__ = ["ALGOS", "Agent", "AgentConfig", "Batch", "Transitions", "algo_names", "config_class",
           "config_options", "get_algo", "make_config"]

ALGOS: dict[str, str] = {
    "dql": "offbench.agents.dql:DQL",
    "cql": "offbench.agents.cql:CQL",
    "iql": "offbench.agents.iql:IQL",
    "diql": "offbench.agents.diql:DIQL",
    "bc": "offbench.agents.bc:BC",
}


def _plugins() -> dict[str, str]:
    return {ep.name: ep.value for ep in entry_points(group="offbench.algos")}


def algo_names() -> list[str]:
    """Built-in names, then installed plugins'."""
    return list(ALGOS) + sorted(set(_plugins()) - set(ALGOS))


def _load(path: str, shown: str) -> type:
    module_name, _, attr = path.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise OffbenchError(
            f"cannot import '{module_name}' for --algo {shown} ({exc}): check the module "
            "is installed or on PYTHONPATH"
        ) from None
    try:
        obj = getattr(module, attr)
    except AttributeError:
        raise OffbenchError(
            f"module '{module_name}' has no '{attr}' (from --algo {shown})"
        ) from None
    missing = [m for m in ("update", "q_values", "act", "state_dict", "load_state_dict")
               if not callable(getattr(obj, m, None))]
    if not isinstance(obj, type) or missing:
        raise OffbenchError(
            f"--algo {shown} is not an agent class (missing {', '.join(missing) or 'a class'}): "
            "see offbench.agents.base.Agent"
        )
    return obj


def get_algo(name: str) -> type:
    """The agent class for a registered name, a plugin name, or ``package.module:Class``."""
    if name in ALGOS:
        return _load(ALGOS[name], name)
    plugins = _plugins()
    if name in plugins:
        return _load(plugins[name], name)
    if ":" in name:
        return _load(name, name)
    raise OffbenchError(
        f"unknown algorithm '{name}'.{did_you_mean(name, algo_names())} "
        f"Known: {', '.join(algo_names())}, or pass package.module:Class"
    )


def __getattr__(name: str):
    # The torch-using interface types load on first use, so `offbench --help` stays fast.
    if name in ("Agent", "Batch", "Transitions", "QAgent"):
        from offbench.agents import base

        return getattr(base, name)
    raise AttributeError(f"module 'offbench.agents' has no attribute {name!r}")
