"""The one way a trained agent is rebuilt from its run folder.

The algorithm and agent config come from the run's config (checked against the class
installed now), the weights from its checkpoint (read as tensors only, so a checkpoint
cannot run code). ``offbench.load_agent``, ``offbench evaluate`` and ``qerror`` all load
agents here.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import torch

from offbench.agents import config_class, config_options, get_algo, make_config, recorded_config
from offbench.agents.config import needs_obs_shape
from offbench.envs import make_env
from offbench.errors import InvalidInputError
from offbench.runs.checkpoint import load_checkpoint, load_weights, restore_state
from offbench.runs.files import CHECKPOINT, CONFIG, WEIGHTS
from offbench.runs.store import has_file, run_file, run_json


def has_weights(run_dir: str | Path) -> bool:
    """Whether a run keeps networks to load: its checkpoint, or a packed run's weights."""
    return (Path(run_dir) / CHECKPOINT).is_file() or has_file(run_dir, WEIGHTS)


def run_record(run_dir: Path) -> dict[str, Any]:
    """A trained run's config record; one line when the folder is no trained run."""
    if not has_file(run_dir, CONFIG) or not has_weights(run_dir):
        name = CONFIG if not has_file(run_dir, CONFIG) else f"{CHECKPOINT} (or {WEIGHTS})"
        raise InvalidInputError(
            f"{run_dir} holds no {name}: not a run folder (offbench.fit and `offbench "
            "eval` write one per seed, under <out>/<dataset>/<algo>/seed<k>)")
    config = run_json(run_dir, CONFIG)
    if not isinstance(config, dict) or not isinstance(config.get("config"), dict):
        raise InvalidInputError(f"{run_dir / CONFIG} is not a run's {CONFIG}")
    return config


def _dims(record: dict[str, Any]) -> tuple[int, int]:
    """(obs_dim, num_actions) the agent was built with: recorded, or the env's spaces."""
    if "obs_dim" in record and "num_actions" in record:
        return int(record["obs_dim"]), int(record["num_actions"])
    shape, num_actions = _spaces(record)
    return math.prod(shape), num_actions


def _spaces(record: dict[str, Any]) -> tuple[tuple[int, ...], int]:
    """(observation shape, number of actions) of the env the run trained for."""
    data = record["dataset"]
    env = make_env(data["env_id"], **(data.get("env_kwargs") or {}))
    try:
        return tuple(int(d) for d in env.observation_space.shape), int(env.action_space.n)
    finally:
        env.close()


def load_agent(run_dir: str | Path, device: str = "cpu",
               dims: tuple[int, int] | None = None):
    """The agent of a run folder, with the weights of its last checkpoint (or, in a packed
    run, of its weights file), ready to ``act``.

    ``device`` replaces the device it trained on; ``dims`` (obs_dim, num_actions) spares
    building the environment when the caller knows them. Fields an older config held
    that the agent's config no longer has (the run protocol moved out) are dropped, and
    one it lacks whose default changed since reads as the old default (IQL's greedy
    ``policy``). A plugin's algorithm must be installed, as it was for training.
    """
    run_dir = Path(run_dir)
    record = run_record(run_dir)
    cls = get_algo(record["algo"])
    trained = record.get("algo_class")
    if trained and trained != f"{cls.__module__}:{cls.__qualname__}":
        raise InvalidInputError(
            f"{run_dir} was trained with {trained}, but algorithm '{record['algo']}' is now "
            f"{cls.__module__}:{cls.__qualname__}; install the package that trained it")
    cfg_cls = config_class(cls)
    known = {o["name"] for o in config_options(cfg_cls)}
    saved = {k: v for k, v in recorded_config(cfg_cls, record["config"]).items() if k in known}
    if "device" in known:
        saved["device"] = device
    config = make_config(cls, saved)
    # The conv encoder is built for the images' shape, which the env's space gives.
    shape = {"obs_shape": _spaces(record)[0]} if needs_obs_shape(config) else {}
    with torch.random.fork_rng(devices=[]):  # building draws initial weights: keep the caller's RNG
        agent = cls(config, *(dims or _dims(record)), **shape)
    if (run_dir / CHECKPOINT).is_file():
        state = load_checkpoint(run_dir / CHECKPOINT)["agent"]
    else:  # a packed run's final networks; the rest (optimizers) as freshly built
        kept = load_weights(run_file(run_dir, WEIGHTS), run_dir / WEIGHTS)["agent"]
        state = restore_state(agent.state_dict(), kept)
    agent.load_state_dict(state)
    return agent
