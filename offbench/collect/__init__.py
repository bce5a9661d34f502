"""Data collection: behaviour policies registered by name, recorded into the store."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from typing import Any

from offbench.collect.recorder import EpisodeRecorder
from offbench.envs import make_env
from offbench.errors import OffbenchError, did_you_mean

# name -> "module:function" (Gymnasium-style entry points, imported lazily).
POLICIES: dict[str, str] = {
    "random": "offbench.collect.policies:random_policy",
    "dqlrnd": "offbench.collect.dqlrnd:collect_dqlrnd",
    "expert": "offbench.collect.dqlrnd:collect_expert",
    "medium": "offbench.collect.dqlrnd:collect_medium",
    "gridworld-uniform": "offbench.collect.gridworld_uniform:collect_gridworld_uniform",
}


def get_policy(name: str) -> Callable:
    if name not in POLICIES:
        raise OffbenchError(
            f"unknown policy '{name}'.{did_you_mean(name, POLICIES)} "
            f"Available: {', '.join(sorted(POLICIES))}"
        )
    module, attr = POLICIES[name].split(":")
    return getattr(importlib.import_module(module), attr)


def coerce_options(fn: Callable, options: dict[str, str]) -> dict[str, Any]:
    """Convert ``key=value`` strings to the types of ``fn``'s keyword defaults."""
    params = inspect.signature(fn).parameters
    fixed = {"env", "steps", "seed", "recorder", "on_episode"}
    allowed = {k: p for k, p in params.items() if k not in fixed}
    out: dict[str, Any] = {}
    for key, raw in options.items():
        if key not in allowed:
            raise OffbenchError(
                f"unknown option '{key}' for this policy.{did_you_mean(key, allowed)} "
                f"Options: {', '.join(sorted(allowed)) or 'none'}"
            )
        default = allowed[key].default
        try:
            if isinstance(default, bool):
                if raw.lower() not in ("true", "false", "1", "0"):
                    raise ValueError(raw)
                out[key] = raw.lower() in ("true", "1")
            elif default is inspect.Parameter.empty or default is None:
                out[key] = raw
            else:
                out[key] = type(default)(raw)
        except ValueError:
            raise OffbenchError(
                f"option {key}={raw!r}: expected a {type(default).__name__}"
            ) from None
    return out


def _reference_scores(env_id: str) -> dict[str, Any]:
    """Reference scores for envs offbench documents; none (raw returns) for others,
    since a made-up expert score would make normalized scores meaningless."""
    from offbench.collect.refscores import reference_scores

    try:
        return reference_scores(env_id)
    except OffbenchError:
        return {}


def collect(
    env_id: str,
    policy: str,
    steps: int,
    seed: int,
    dataset_id: str,
    options: dict[str, str] | None = None,
    on_step: Callable[[int, int, float | None], None] | None = None,
    metadata: dict[str, Any] | None = None,
) -> str:
    """Run ``policy`` for ``steps`` env steps on ``env_id`` and install the dataset.

    ``on_step(steps_done, episodes_done, last_return)`` is called after every
    episode (for progress bars). Returns the dataset id. Nothing is installed
    unless the whole collection finishes.
    """
    from offbench.data import store
    from offbench.data.ids import parse_id

    if steps <= 0:
        raise OffbenchError(f"--steps must be a positive number of env steps, got {steps}")
    did = str(parse_id(dataset_id))
    if store.is_installed(did):
        # Fail before spending the budget; identical re-collection is still allowed
        # by the store, but we cannot know the content before collecting it.
        raise OffbenchError(
            f"{did} already exists and versions are immutable; use "
            f"{store.next_free_version(did)} or `offbench datasets delete {did}` first"
        )
    fn = get_policy(policy)
    kwargs = coerce_options(fn, options or {})
    env = make_env(env_id)
    recorder = EpisodeRecorder()
    episodes = 0

    def on_episode(ret: float) -> None:
        nonlocal episodes
        episodes += 1
        if on_step is not None:
            on_step(recorder.num_steps, episodes, ret)

    try:
        recipe = fn(env, steps, seed, recorder, on_episode, **kwargs)
    finally:
        env.close()
    if on_step is not None:
        on_step(recorder.num_steps, episodes, None)
    meta = {
        "env_id": env.spec.id,
        "env_spec": env.spec.to_json(),
        "algorithm_name": recipe.get("algorithm_name", policy),
        "code_permalink": "https://github.com/offbench/offbench",
        "author": "offbench",
        "policy": policy,
        "seed": seed,
        "recipe": {
            "command": (
                f"offbench collect --env {env_id} --policy {policy} --steps {steps} "
                f"--seed {seed} --id {did}"
                + "".join(f" --opt {k}={v}" for k, v in sorted((options or {}).items()))
            ),
            **recipe,
        },
    }
    meta.update(_reference_scores(env.spec.id))
    meta.update(metadata or {})
    store.write_dataset(
        did,
        recorder.arrays(),
        observation_space=env.observation_space,
        action_space=env.action_space,
        metadata=meta,
    )
    return did
