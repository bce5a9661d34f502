"""The shared config vocabulary and the one place that lists, parses and validates options.

Kept free of torch so ``offbench --help`` stays fast.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from offbench.errors import OffbenchError, did_you_mean


def option(default: Any, help: str, choices: tuple[str, ...] | None = None) -> Any:
    """A config field with the help text ``offbench eval --list-options`` shows."""
    return field(default=default, metadata={"help": help, "choices": choices})


@dataclass
class AgentConfig:
    """Options every agent shares; one vocabulary across algorithms, CLI and run files."""

    seed: int = option(0, "seed for network init, batch sampling and evaluation envs")
    batch_size: int = option(256, "transitions per update (IQL/CQL papers: 256)")
    gamma: float = option(0.99, "discount factor (DQN, Mnih et al. 2015: 0.99)")
    lr: float = option(3e-4, "Adam learning rate for every network (IQL/CQL papers: 3e-4)")
    hidden: tuple[int, ...] = option((256, 256), "MLP hidden widths, e.g. 256,256 (IQL: 2x256)")
    num_updates: int = option(5000, "gradient updates to run (what --steps sets)")
    eval_every: int = option(1000, "evaluate (and checkpoint) every this many updates")
    eval_episodes: int = option(10, "greedy episodes per evaluation, run as one vector env")
    log_every: int = option(100, "average metrics over this many updates per metrics.jsonl line")
    device: str = option("cpu", "torch device: cpu, cuda, cuda:1, mps")
    threads: int = option(1, "torch CPU threads (1: two threads collapse on a busy shared core)")
    target_update: str = option(
        "polyak", "target network update: polyak (every update) or hard (copy)", ("polyak", "hard")
    )
    tau_polyak: float = option(0.005, "Polyak rate for target_update=polyak (TD3/SAC: 0.005)")
    target_every: int = option(1000, "updates between copies for target_update=hard")
    huber: bool = option(False, "Huber (smooth L1) TD loss instead of squared error")


def config_class(agent_cls: type) -> type:
    """The agent's config dataclass (``AgentConfig`` when it declares none)."""
    cfg = getattr(agent_cls, "Config", AgentConfig)
    if not dataclasses.is_dataclass(cfg):
        raise OffbenchError(f"{agent_cls.__name__}.Config must be a dataclass")
    return cfg


def config_options(cfg_cls: type) -> list[dict[str, Any]]:
    """Each field's name, default, help and choices, in declaration order."""
    out = []
    for f in dataclasses.fields(cfg_cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out.append(
            {
                "name": f.name,
                "default": default,
                "help": f.metadata.get("help", ""),
                "choices": f.metadata.get("choices"),
            }
        )
    return out


def _parse(name: str, text: str, default: Any) -> Any:
    text = text.strip()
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
            return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        if isinstance(default, tuple):
            like = "comma-separated integers like " + ",".join(map(str, default))
        else:
            like = f"a {type(default).__name__} like {default!r}"
        raise OffbenchError(f"--set {name}={text}: expected {like}") from None
    return text


def make_config(agent_cls: type, overrides: dict[str, Any] | None = None) -> Any:
    """Build the agent's config from defaults plus overrides (strings are parsed).

    Unknown keys, unparsable values, choices and non-positive budgets are user errors.
    """
    cfg_cls = config_class(agent_cls)
    opts = {o["name"]: o for o in config_options(cfg_cls)}
    kwargs = {}
    for key, value in (overrides or {}).items():
        if key not in opts:
            raise OffbenchError(
                f"unknown option '{key}' for {agent_cls.__name__}.{did_you_mean(key, opts)} "
                "See `offbench eval --algo NAME --list-options`."
            )
        o = opts[key]
        if isinstance(value, str) and not isinstance(o["default"], str):
            value = _parse(key, value, o["default"])
        if o["choices"] and value not in o["choices"]:
            raise OffbenchError(f"{key}={value!r}: choose one of {', '.join(o['choices'])}")
        kwargs[key] = value
    config = cfg_cls(**kwargs)
    for key in ("num_updates", "batch_size", "eval_every", "eval_episodes", "log_every"):
        if key in opts and getattr(config, key) <= 0:
            flag = {
                "num_updates": "--steps", "eval_every": "--eval-every",
                "eval_episodes": "--eval-episodes",
            }.get(key, key)
            raise OffbenchError(f"{flag} must be a positive integer, got {getattr(config, key)}")
    return config
