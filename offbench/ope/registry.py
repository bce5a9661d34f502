"""Estimator registry: built-ins by name, users' own through the ``offbench.ope``
entry-point group (``myest = "mypkg.ope:MyEstimator"`` in their pyproject.toml) or a
``package.module:Class`` path, as agents come in (:mod:`offbench.agents.registry`).

The agents' registry is about agent classes (constructor, stackable, Q-values checks),
so this one is its own, ~40 lines: a name -> ``"module:attr"`` table read lazily. An
entry names a class built with no arguments, or an estimator instance; either way it
must have the :class:`~offbench.ope.base.Estimator` attributes.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

from offbench.errors import InvalidInputError, UnknownIdError, did_you_mean
from offbench.ope.base import Estimator

GROUP = "offbench.ope"
_BUILTINS = {"fqe": "offbench.ope.fqe:FQE", "init_q": "offbench.ope.init_q:InitialQ",
             "td": "offbench.ope.td:TDError", "agree": "offbench.ope.agree:ActionAgreement"}
_REGISTRY: dict[str, str] = dict(_BUILTINS)


def register(name: str, entry_point: str) -> None:
    """Add an estimator by ``"package.module:Class"``; the same name twice must agree."""
    if ":" not in entry_point or not name or "," in name:
        raise InvalidInputError(f"estimator {name!r} -> {entry_point!r}: give a name without "
                                "',' and an entry point 'package.module:Class'")
    if _REGISTRY.get(name, entry_point) != entry_point:
        raise InvalidInputError(f"estimator {name} is already {_REGISTRY[name]}; pick another name")
    _REGISTRY[name] = entry_point


def _plugins() -> dict[str, str]:
    return {ep.name: ep.value for ep in entry_points(group=GROUP)}


def estimator_names() -> list[str]:
    """Built-ins in their order, then registered and installed ones alphabetically."""
    extra = (set(_REGISTRY) | set(_plugins())) - set(_BUILTINS)
    return [*_BUILTINS, *sorted(extra)]


def get_estimator(name: str, **kwargs: Any) -> Estimator:
    """The estimator called ``name`` (a name, a plugin's, or ``package.module:Class``),
    built with ``kwargs`` when its entry is a class."""
    path = _REGISTRY.get(name) or _plugins().get(name) or (name if ":" in name else None)
    if path is None:
        raise UnknownIdError(f"unknown estimator '{name}'.{did_you_mean(name, estimator_names())} "
                             f"Known: {', '.join(estimator_names())}, or pass package.module:Class")
    module, _, attr = path.partition(":")
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise UnknownIdError(f"cannot load estimator {name} from {path} ({exc})") from None
    est = obj(**kwargs) if isinstance(obj, type) else obj
    if not isinstance(est, Estimator):
        raise InvalidInputError(f"estimator {name} ({path}) lacks name, needs_q, "
                                "estimates_value, higher_is_better or estimate(): see "
                                "offbench.ope.base.Estimator")
    return est
