"""The shared config vocabulary and the one place that lists, parses and validates options.

Kept free of torch so ``offbench --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

from offbench.errors import InvalidInputError, OffbenchError, did_you_mean
from offbench.flags import own_flag

_NOTHING = object()  # ``absent`` not given: a run without the field used today's default


def option(default: Any, help: str, choices: tuple[str, ...] | None = None, *,
           lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           hi_open: bool = False, min_len: int | None = None, max_len: int | None = None,
           check: Callable[[str, Any], None] | None = None, absent: Any = _NOTHING) -> Any:
    """A config field with its help text (``offbench eval --list-options``) and its bounds.

    ``lo``/``hi`` bound a number, or each entry of a tuple of ints (``min_len`` and
    ``max_len`` bound its length); ``lo_open``/``hi_open`` exclude the bound itself.
    ``check(name, value)`` raises for anything a range cannot say (a device that must exist).
    ``absent`` is for a field whose default changed: the value a recorded config that
    lacks the field was trained with (:func:`recorded_config`), the old default.
    """
    meta = {"help": help, "choices": choices, "lo": lo, "hi": hi, "lo_open": lo_open,
            "hi_open": hi_open, "min_len": min_len, "max_len": max_len, "check": check}
    if absent is not _NOTHING:
        meta["absent"] = absent
    return field(default=default, metadata=meta)


def recorded_config(cfg_cls: type, saved: dict[str, Any]) -> dict[str, Any]:
    """A run's recorded agent config as it trained: each field it lacks whose default has
    changed since (an ``absent`` value) filled with the old default, so an old run is
    rebuilt and compared as what it was. Fields without one take today's default later."""
    if not dataclasses.is_dataclass(cfg_cls):
        return dict(saved)
    then = {f.name: f.metadata["absent"] for f in dataclasses.fields(cfg_cls)
            if "absent" in f.metadata}
    return {**then, **saved}


def check_device(name: str, value: str) -> None:
    """A torch device this machine has: cpu always, cuda[:N] and mps only when present."""
    if value == "cpu":
        return
    try:
        dev = torch.device(value)
    except (RuntimeError, ValueError, TypeError):
        raise InvalidInputError(
            f"{name}={value}: not a torch device; use cpu, cuda, cuda:N or mps"
        ) from None
    if dev.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise InvalidInputError(
                f"{name}={value}: this torch build has no CUDA or no GPU is visible; use "
                f"{name}=cpu"
            )
        if dev.index is not None and dev.index >= count:
            raise InvalidInputError(
                f"{name}={value}: only {count} CUDA device(s) here (cuda:0 to cuda:{count - 1})"
            )
    elif dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise InvalidInputError(f"{name}={value}: MPS is not available here; use {name}=cpu")
    elif dev.type != "cpu":
        raise InvalidInputError(f"{name}={value}: unsupported device; use cpu, cuda[:N] or mps")


# The observation encoders (offbench.agents.nets.encoder_net builds them).
ENCODERS = ("mlp", "conv")
# The conv encoder's kernel: an image smaller than this in height or width has no output.
CONV_KERNEL = 3

# Sizes that fit in memory by a wide margin; anything larger is a typo, refused up front.
MAX_WIDTH = 16_384
MAX_LAYERS = 16
MAX_BATCH = 65_536
MAX_SEED = 2**32 - 1
# Evaluation runs its episodes as one vector env: more than this is a typo, not precision.
MAX_EVAL_EPISODES = 10_000


@dataclass
class AgentConfig:
    """Options every agent shares; one vocabulary across algorithms, CLI and run files.

    Every field is checked against its declared bounds on construction, so a bad value
    fails with one line before any work starts.
    """

    seed: int = option(0, "seed for network init, batch sampling and evaluation envs; "
                       "set per run by --seeds, not by --set", lo=0, hi=MAX_SEED)
    batch_size: int = option(256, "transitions per update (IQL/CQL papers: 256)",
                             lo=1, hi=MAX_BATCH)
    gamma: float = option(0.99, "discount factor (DQN, Mnih et al. 2015: 0.99)", lo=0.0, hi=1.0)
    lr: float = option(3e-4, "Adam learning rate for every network (IQL/CQL papers: 3e-4)",
                       lo=0.0)
    hidden: tuple[int, ...] = option((256, 256), "MLP hidden widths, e.g. 256,256 (IQL: 2x256)",
                                     lo=1, hi=MAX_WIDTH, max_len=MAX_LAYERS)
    num_updates: int = option(5000, "gradient updates to run (what --steps sets)", lo=1)
    eval_every: int = option(1000, "evaluate (and checkpoint) every this many updates", lo=1)
    eval_episodes: int = option(10, "greedy episodes per evaluation, run as one vector env",
                                lo=1, hi=MAX_EVAL_EPISODES)
    log_every: int = option(100, "average metrics over this many updates per metrics log line",
                            lo=1)
    device: str = option("cpu", "torch device: cpu, cuda, cuda:1, mps", check=check_device)
    threads: int = option(1, "torch CPU threads (1: two threads collapse on a busy shared core)",
                          lo=1, hi=1024)
    target_update: str = option(
        "polyak", "target network update: polyak (every update) or hard (copy)", ("polyak", "hard")
    )
    tau_polyak: float = option(0.005, "Polyak rate for target_update=polyak (TD3/SAC: 0.005)",
                               lo=0.0, hi=1.0, lo_open=True)
    target_every: int = option(1000, "updates between copies for target_update=hard", lo=1)
    huber: bool = option(False, "Huber (smooth L1) TD loss instead of squared error")
    encoder: str = option(
        "mlp", "observation encoder of every network on s: mlp (the flat observation) or conv "
        "(image observations (H, W, C): one 3x3 convolution of 16 channels, ReLU, then the "
        "hidden layers; MinAtar's network, Young & Tian 2019)", ENCODERS)

    def __post_init__(self) -> None:
        validate(self)


# Shared options that the agent bases (offbench.agents.base) implement inside methods, by
# the methods each needs: ``after_update`` moves the target net and ``update`` must call
# it; ``update`` computes the Huber TD loss. The class that writes one of these methods
# vouches for the options its code honours in its own ``supports`` (inherited values do
# not count, as with ``stackable``); set off its default, an option nobody vouches for is
# refused in one line, not silently ignored.
TARGET_OPTIONS = ("target_update", "tau_polyak", "target_every")
# ``encoder`` is implemented where the networks are built: ``mlp`` (NetAgent's builder)
# and the constructor, which must take the ``obs_shape`` it needs and build with it.
OPTION_METHODS: dict[str, tuple[str, ...]] = {
    "huber": ("update",), **{name: ("update", "after_update") for name in TARGET_OPTIONS},
    "encoder": ("mlp", "__init__"),
}


def unimplemented(agent_cls: type, name: str) -> str | None:
    """The ``Class.method`` that would ignore shared option ``name``, or None if
    ``agent_cls`` implements it (see ``OPTION_METHODS``)."""
    for method in OPTION_METHODS.get(name, ()):
        # The class whose own code runs for ``method`` (the agent itself if none has it).
        owner = next((c for c in agent_cls.__mro__ if method in vars(c)), agent_cls)
        if name not in vars(owner).get("supports", ()):
            return f"{owner.__name__}.{method}"
    return None


def ignored_options(agent_cls: type, config: Any) -> list[tuple[str, str]]:
    """(option, ``Class.method`` that would ignore it) for each shared option ``config``
    sets off its default that ``agent_cls`` does not implement."""
    defaults = {f.name: _default(f) for f in dataclasses.fields(config)}
    ignored = []
    for name in OPTION_METHODS:
        if name in defaults and getattr(config, name) != defaults[name]:
            where = unimplemented(agent_cls, name)
            if where:
                ignored.append((name, where))
    return ignored


def check_options(agent_cls: type, config: Any) -> None:
    """Refuse a shared option set off its default that the agent would silently ignore."""
    ignored = ignored_options(agent_cls, config)
    if not ignored:
        return
    name, where = ignored[0]
    default = next(_default(f) for f in dataclasses.fields(config) if f.name == name)
    raise InvalidInputError(
        f"{agent_cls.__name__} does not implement {name}={getattr(config, name)!r} ({where} "
        f"does not list '{name}' in its supports); leave {name} at its default {default!r}"
    )


def needs_obs_shape(config: Any) -> bool:
    """Whether the agent is built with ``obs_shape=`` (the observation's shape) as well as
    its flat ``obs_dim``: the conv encoder turns flat rows back into images. Other
    encoders (and configs without one) build as before, so no other agent sees it."""
    return getattr(config, "encoder", "mlp") == "conv"


def check_encoder(config: Any, obs_shape: Any) -> None:
    """Refuse, in one line, an encoder these observations cannot feed (conv on a vector)."""
    if not needs_obs_shape(config):
        return
    shape = tuple(int(d) for d in obs_shape) if obs_shape is not None else None
    if shape is None or len(shape) != 3 or min(shape[:2]) < CONV_KERNEL or shape[2] < 1:
        shown = "unknown" if shape is None else str(shape)
        raise InvalidInputError(
            f"encoder=conv needs image observations (height, width, channels), at least "
            f"{CONV_KERNEL}x{CONV_KERNEL}; these observations have shape {shown}: use "
            "encoder=mlp")


def config_class(agent_cls: type) -> type:
    """The agent's config dataclass (``AgentConfig`` when it declares none)."""
    cfg = getattr(agent_cls, "Config", AgentConfig)
    if not dataclasses.is_dataclass(cfg):
        raise OffbenchError(f"{agent_cls.__name__}.Config must be a dataclass")
    return cfg


def config_options(cfg_cls: type) -> list[dict[str, Any]]:
    """Each field's name, default, help, choices and bounds (text or None), in order."""
    out = []
    for f in dataclasses.fields(cfg_cls):
        default = _default(f)
        out.append({"name": f.name, "default": default, "help": f.metadata.get("help", ""),
                    "choices": f.metadata.get("choices"), "bounds": _bounds_text(f, default)})
    return out


def _bounds_text(f: dataclasses.Field, default: Any) -> str | None:
    meta = f.metadata
    if meta.get("lo") is None and meta.get("hi") is None:
        return None
    if isinstance(default, tuple):
        count = _count_text(meta)
        return f"each {_requirement(meta, integer=True)}" + (f"; {count}" if count else "")
    return _requirement(meta, integer=isinstance(default, int) and not isinstance(default, bool))


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _requirement(meta: Any, integer: bool) -> str:
    lo, hi = meta.get("lo"), meta.get("hi")
    if integer:
        if lo == 1 and hi is None:
            return "a positive integer"
        if hi is None:
            return "an integer" if lo is None else f"an integer >= {_num(lo)}"
        return f"an integer from {_num(lo)} to {_num(hi)}"
    if lo is not None and hi is not None:
        left, right = "(" if meta.get("lo_open") else "[", ")" if meta.get("hi_open") else "]"
        return f"a number in {left}{_num(lo)}, {_num(hi)}{right}"
    if lo is not None:
        return f"a finite number {'>' if meta.get('lo_open') else '>='} {_num(lo)}"
    if hi is not None:
        return f"a finite number {'<' if meta.get('hi_open') else '<='} {_num(hi)}"
    return "a finite number"


def _count_text(meta: Any) -> str:
    """How many entries a tuple option takes, e.g. '1 to 16 of them'; '' if any number."""
    least, most = meta.get("min_len"), meta.get("max_len")
    if least is not None and most is not None:
        return f"{least} to {most} of them"
    if most is not None:
        return f"at most {most}"
    return f"at least {least}" if least is not None else ""


def _in_range(x: float, meta: Any) -> bool:
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (x < lo or (meta.get("lo_open") and x == lo)):
        return False
    return hi is None or not (x > hi or (meta.get("hi_open") and x == hi))


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _checked(f: dataclasses.Field, value: Any) -> Any:
    """``value`` of field ``f`` in its canonical type, or one line saying what is wrong."""
    meta, default = f.metadata, _default(f)
    shown = own_flag(f.name) or f.name  # a flag of its own: the one the user typed

    def bad(requirement: str) -> InvalidInputError:
        # A width list shows as typed (hidden=''), not as the tuple it was parsed into.
        got = (",".join(map(str, value)) if isinstance(value, list | tuple)
               and isinstance(default, tuple) else value)
        return InvalidInputError(f"{shown} must be {requirement}, got {got!r}")

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad("true or false")
    elif isinstance(default, int):
        if not _is_int(value) or not _in_range(value, meta):
            raise bad(_requirement(meta, integer=True))
        value = int(value)
    elif isinstance(default, float):
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
        if not ok or not math.isfinite(value) or not _in_range(value, meta):
            raise bad(_requirement(meta, integer=False))
        value = float(value)
    elif isinstance(default, tuple):
        least, most = meta.get("min_len") or 0, meta.get("max_len")
        ok = isinstance(value, list | tuple) and least <= len(value) <= (most or len(value))
        if not ok or not all(_is_int(x) and _in_range(x, meta) for x in value):
            each = _requirement(meta, integer=True).replace("integer", "integers", 1)
            each = each.removeprefix("an ").removeprefix("a ")
            count = _count_text(meta)
            raise bad(f"comma-separated {each}" + (f" ({count})" if count else ""))
        value = tuple(int(x) for x in value)
    elif isinstance(default, str) and not isinstance(value, str):
        raise bad("a string")
    choices = meta.get("choices")
    if choices and value not in choices:
        raise InvalidInputError(f"{f.name}={value!r}: choose one of {', '.join(choices)}")
    if meta.get("check"):
        meta["check"](f.name, value)
    return value


def validate(config: Any) -> None:
    """Check every field of a config dataclass against its declared type and bounds.

    Values are normalized in place (a list of widths becomes a tuple, an integral float
    field an exact float), so a config read back from JSON equals the one written.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        checked = _checked(f, value)
        if checked is not value:
            object.__setattr__(config, f.name, checked)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _parse(name: str, text: str, default: Any) -> Any:
    text = text.strip()
    if isinstance(default, tuple) and not text:
        raise InvalidInputError(
            f"--set {name}= is empty: give comma-separated integers like "
            f"{','.join(map(str, default))}, or --set {name}=none for no layers")
    try:
        if isinstance(default, bool):
            low = text.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if isinstance(default, int):
            return int(text)
        if isinstance(default, float):
            return float(text)
        if isinstance(default, tuple):
            # An empty value or entry (hidden=, 64,,64, a trailing comma) is a typo, not a
            # missing layer: no layers at all (a linear network) is asked for by name.
            return () if text.lower() == "none" else tuple(int(x) for x in text.split(","))
    except ValueError:
        if isinstance(default, tuple):
            like = "comma-separated integers like " + ",".join(map(str, default))
        else:
            like = f"a {type(default).__name__} like {default!r}"
        raise InvalidInputError(f"--set {name}={text}: expected {like}") from None
    return text


def make_config(agent_cls: type, overrides: dict[str, Any] | None = None) -> Any:
    """Build the agent's config from defaults plus overrides (strings are parsed).

    Unknown keys, unparsable values, values out of their declared bounds and shared
    options the agent does not implement (:func:`check_options`) are user errors, raised
    before any work starts.
    """
    cfg_cls = config_class(agent_cls)
    opts = {o["name"]: o for o in config_options(cfg_cls)}
    kwargs = {}
    for key, value in (overrides or {}).items():
        if key not in opts:
            raise InvalidInputError(
                f"unknown option '{key}' for {agent_cls.__name__}.{did_you_mean(key, opts)} "
                "See `offbench eval --algo NAME --list-options`."
            )
        default = opts[key]["default"]
        if isinstance(value, str) and not isinstance(default, str):
            value = _parse(key, value, default)
        kwargs[key] = value
    config = cfg_cls(**kwargs)
    if not isinstance(config, AgentConfig):
        validate(config)  # a third-party config: its declared types, and bounds if any
    check_options(agent_cls, config)
    return config
