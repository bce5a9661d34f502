"""Algorithm specs: what offbench knows about an algorithm before (and without) importing it.

An :class:`AlgoSpec` is to an agent what Gymnasium's ``EnvSpec`` is to an environment:
its name, a ``"module:Class"`` entry point imported only when used, its capabilities
(``stackable``: many seeds train as one stacked model; ``has_q_values``: it exposes
Q(s, .) that a Q error can be measured on) and where it sorts in tables and figures.
The training loop, the report commands and the CLI all ask the spec, never a list of
their own.

Third-party algorithms come in three ways, all ending in a spec:

- ``register(AlgoSpec("mymethod", "mypkg.agent:MyAgent", ...))`` from their own code;
- the ``offbench.algos`` entry-point group (``mymethod = "mypkg.agent:MyAgent"`` in
  their pyproject.toml), the spec read off the class when first asked for, or
  ``mymethod = "mypkg.agent:SPEC"`` naming an :class:`AlgoSpec`;
- ``--algo mypkg.agent:MyAgent`` directly, likewise.

Every class is checked when loaded: its spec's promises, and a constructor offbench can
call as ``Agent(config, obs_dim, num_actions[, stack_size])``. :func:`algo_origin` names
the installed distribution (and version) a third-party class comes from.

Kept free of torch so ``offbench --help`` stays fast.
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import inspect
from dataclasses import dataclass
from importlib.metadata import entry_points

from offbench.errors import InvalidInputError, UnknownIdError, did_you_mean

# Registered specs sort by ``order``; classes named by path or plugin come after them.
UNREGISTERED_ORDER = 1000
_REQUIRED = ("update", "act", "state_dict", "load_state_dict")
CONSTRUCTOR = "Agent(config, obs_dim, num_actions[, stack_size])"


@dataclass(frozen=True)
class AlgoSpec:
    """One algorithm: name, entry point, capabilities and display order."""

    name: str
    entry_point: str  # "package.module:Class"
    stackable: bool = False
    has_q_values: bool = True
    order: int = UNREGISTERED_ORDER
    label: str = ""  # shown in tables and legends; the name when empty

    @property
    def display(self) -> str:
        return self.label or self.name

    def load(self) -> type:
        """Import the agent class and check it keeps the promises this spec makes."""
        cls = _import(self.entry_point, self.name)
        if self.has_q_values and not callable(getattr(cls, "q_values", None)):
            raise InvalidInputError(
                f"algorithm {self.name} says it has Q-values but {cls.__name__} has no "
                "q_values method: add one or register it with has_q_values=False"
            )
        if self.stackable and not own_stackable(cls):
            raise InvalidInputError(
                f"algorithm {self.name} says it is stackable but {cls.__name__} does not set "
                "stackable = True itself: set it on the class or register stackable=False"
            )
        check_constructor(cls, stacked=self.stackable)
        return cls


def check_constructor(cls: type, stacked: bool = False) -> None:
    """Refuse, in one line, a class offbench cannot build as ``cls(config, obs_dim,
    num_actions)`` (plus ``stack_size=S`` when ``stacked``), before any work starts."""
    try:
        sig = inspect.signature(cls)
    except (TypeError, ValueError):
        return  # no introspectable signature (a C type): the call itself will tell
    try:
        if stacked:
            sig.bind(None, 1, 1, stack_size=2)
        else:
            sig.bind(None, 1, 1)
    except TypeError as exc:
        raise InvalidInputError(
            f"cannot build {cls.__module__}:{cls.__qualname__}{sig} ({exc}): offbench builds "
            f"agents as {CONSTRUCTOR}; give {cls.__name__}.__init__ that signature"
            + (" (stack_size is a keyword; or set stackable = False)" if stacked else "")
        ) from None


def own_stackable(cls: type) -> bool:
    """The class's own ``stackable = True`` (a subclass rewriting ``update`` must vouch again)."""
    return bool(vars(cls).get("stackable", False))


def spec_of_class(name: str, entry_point: str, cls: type) -> AlgoSpec:
    """The spec of an unregistered agent class, read off the class itself."""
    return AlgoSpec(name, entry_point, stackable=own_stackable(cls),
                    has_q_values=callable(getattr(cls, "q_values", None)),
                    label=str(getattr(cls, "label", "") or ""))


_REGISTRY: dict[str, AlgoSpec] = {}
_BUILTINS: list[str] = []  # filled once, below


def register(new: AlgoSpec) -> AlgoSpec:
    """Add an algorithm; registering the same spec twice is harmless, a different one an error."""
    if ":" in new.name or not new.name.strip():
        raise InvalidInputError(f"algorithm name {new.name!r} must be non-empty and have no ':'")
    if ":" not in new.entry_point:
        raise InvalidInputError(
            f"entry point {new.entry_point!r} of {new.name} must be 'package.module:Class'"
        )
    old = _REGISTRY.get(new.name)
    if old is not None and old != new:
        raise InvalidInputError(
            f"algorithm {new.name} is already registered as {old.entry_point}; pick another name"
        )
    _REGISTRY[new.name] = new
    return new


def _plugins() -> dict[str, str]:
    return {ep.name: ep.value for ep in entry_points(group="offbench.algos")}


def algo_names() -> list[str]:
    """Registered names in display order, then installed plugins' names alphabetically."""
    registered = sorted(_REGISTRY.values(), key=lambda s: (s.order, s.name))
    return [s.name for s in registered] + sorted(set(_plugins()) - set(_REGISTRY))


def is_registered(name: str) -> bool:
    """Whether ``name`` is a registered algorithm or an installed plugin's, i.e. what the
    user installed, not a ``package.module:Class`` path a file asks offbench to import."""
    return name in _REGISTRY or name in _plugins()


def builtin_names() -> list[str]:
    """The algorithms offbench itself ships, in display order."""
    return display_order(list(_BUILTINS))


def spec(name: str) -> AlgoSpec:
    """The spec of a registered name, a plugin name, or a ``package.module:Class`` path."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    plugins = _plugins()
    if name in plugins:
        return _plugin_spec(name, plugins[name])
    if ":" in name:
        return spec_of_class(name, name, _import(name, name))
    raise UnknownIdError(
        f"unknown algorithm '{name}'.{did_you_mean(name, algo_names())} "
        f"Known: {', '.join(algo_names())}, or pass package.module:Class"
    )


def get_algo(name: str) -> type:
    """The agent class of a registered name, a plugin name, or ``package.module:Class``."""
    return spec(name).load()


def display_order(names: list[str]) -> list[str]:
    """``names`` (registered or not) as tables and figures list them; imports nothing."""
    def key(name: str) -> tuple[int, str]:
        known = _REGISTRY.get(name)
        return (known.order if known else UNREGISTERED_ORDER, name)

    return sorted(dict.fromkeys(names), key=key)


def display_label(name: str) -> str:
    """The label a table or legend shows for ``name`` (the name itself unless registered)."""
    known = _REGISTRY.get(name)
    return known.display if known else name


def _import_attr(path: str, shown: str) -> object:
    module_name, _, attr = path.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UnknownIdError(
            f"cannot import '{module_name}' for --algo {shown} ({exc}): check the module "
            "is installed or on PYTHONPATH"
        ) from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise UnknownIdError(f"module '{module_name}' has no '{attr}' (from --algo {shown})"
                             ) from None


def _import(path: str, shown: str) -> type:
    """The agent class at ``package.module:Class``, checked against the interface."""
    obj = _import_attr(path, shown)
    missing = [m for m in _REQUIRED if not callable(getattr(obj, m, None))]
    if not isinstance(obj, type) or missing:
        raise InvalidInputError(
            f"--algo {shown} is not an agent class (missing {', '.join(missing) or 'a class'}): "
            "see offbench.agents.base.Agent"
        )
    return obj


def _plugin_spec(name: str, path: str) -> AlgoSpec:
    """A plugin's entry point names its agent class, or an :class:`AlgoSpec` for it."""
    obj = _import_attr(path, name)
    if isinstance(obj, AlgoSpec):
        if obj.name != name:
            raise InvalidInputError(
                f"plugin {name} points at the spec of '{obj.name}': name the entry point "
                f"{obj.name} or fix the spec's name"
            )
        return register(obj)
    return spec_of_class(name, path, _import(path, name))


def algo_origin(agent_cls: type) -> dict[str, str] | None:
    """``{"distribution": name, "version": version}`` of the installed package providing
    ``agent_cls``, for a run's config; None for offbench's own classes (its version is
    recorded already) and for a class on no installed distribution (a module on
    PYTHONPATH or in a checkout)."""
    top = agent_cls.__module__.partition(".")[0]
    if top == "offbench":
        return None
    dist = _entry_point_dist(top)
    if dist is None:
        names = _packages_distributions().get(top) or []
        try:
            dist = importlib.metadata.distribution(names[0]) if names else None
        except importlib.metadata.PackageNotFoundError:
            dist = None
    if dist is None:
        return None
    return {"distribution": dist.metadata["Name"], "version": dist.version}


def _entry_point_dist(top: str):
    """The distribution whose ``offbench.algos`` entry point lives in package ``top``."""
    for ep in entry_points(group="offbench.algos"):
        if ep.module.partition(".")[0] == top and getattr(ep, "dist", None) is not None:
            return ep.dist
    return None


@functools.lru_cache(maxsize=1)
def _packages_distributions() -> dict[str, list[str]]:
    return importlib.metadata.packages_distributions()  # scans every installed package


def _register_builtins() -> None:
    builtins = [
        ("dql", "offbench.agents.dql:DQL", True),
        ("cql", "offbench.agents.cql:CQL", True),
        ("iql", "offbench.agents.iql:IQL", True),
        ("diql", "offbench.agents.diql:DIQL", True),
        ("bc", "offbench.agents.bc:BC", False),  # a policy: its outputs are logits
        ("bcq", "offbench.agents.bcq:BCQ", True),  # the standard discrete offline baseline
    ]
    # The paper's order, then BCQ; the tables show the plain names (labels left empty).
    for order, (name, entry, has_q) in enumerate(builtins):
        register(AlgoSpec(name, entry, stackable=True, has_q_values=has_q, order=order))
        _BUILTINS.append(name)


_register_builtins()

__all__ = ["CONSTRUCTOR", "AlgoSpec", "algo_names", "algo_origin", "builtin_names",
           "check_constructor", "display_label", "display_order", "get_algo", "is_registered",
           "own_stackable", "register", "spec", "spec_of_class"]
