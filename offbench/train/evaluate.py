"""Greedy evaluation on seeded, vectorized Gymnasium envs."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import torch

from offbench.errors import OffbenchError, did_you_mean

# Evaluation seeds live far from collection seeds (0..) so no evaluation episode
# replays a dataset episode; every evaluation of a run uses the same seeds.
EVAL_SEED_BASE = 1_000_000


def env_id_of(dataset) -> str:
    """The Gymnasium env id a dataset was collected on (Minari's ``env_spec`` or ``env_id``)."""
    meta = dataset.metadata
    if meta.get("env_id"):
        return str(meta["env_id"])
    spec = meta.get("env_spec")
    if spec:
        try:
            return str(json.loads(spec)["id"] if isinstance(spec, str) else spec["id"])
        except (ValueError, KeyError, TypeError):
            pass
    raise OffbenchError(
        f"dataset {dataset.id} names no environment (metadata env_id / env_spec), so it "
        "cannot be evaluated; re-collect it with `offbench collect`"
    )


def env_kwargs_of(dataset) -> dict:
    """Constructor kwargs recorded in the dataset's ``env_spec`` (e.g. a grid-world layout)."""
    spec = dataset.metadata.get("env_spec")
    try:
        kwargs = (json.loads(spec) if isinstance(spec, str) else spec or {}).get("kwargs")
    except (ValueError, AttributeError):
        return {}
    return dict(kwargs or {})


def eval_seed(seed: int) -> int:
    """First env seed of a run's evaluations; env i of the vector env gets this + i."""
    return EVAL_SEED_BASE + 1000 * int(seed)


def make_eval_env(env_id: str, num_envs: int, **kwargs) -> gym.vector.VectorEnv:
    """A synchronous vector env (one process: no workers to fight over two cores)."""
    import offbench.envs  # noqa: F401  (registers the grid world)

    try:
        return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync", **kwargs)
    except gym.error.Error as exc:
        hint = did_you_mean(env_id, gym.registry.keys())
        raise OffbenchError(f"cannot make evaluation env '{env_id}' ({exc}).{hint}") from None


def evaluate(agent, envs: gym.vector.VectorEnv, seed: int) -> list[float]:
    """Return of the first episode of every sub-env, acting greedily with ``agent.act``.

    Sub-env i is reset with ``seed + i``, so repeated evaluations are comparable.
    Finished sub-envs keep stepping (a vector env steps all at once) but their
    rewards are ignored.
    """
    n = envs.num_envs
    obs, _ = envs.reset(seed=[seed + i for i in range(n)])
    returns = np.zeros(n, dtype=np.float64)
    done = np.zeros(n, dtype=bool)
    with torch.inference_mode():
        while not done.all():
            actions = agent.act(obs)
            actions = actions.cpu().numpy() if isinstance(actions, torch.Tensor) else actions
            obs, reward, term, trunc, _ = envs.step(np.asarray(actions, dtype=np.int64))
            returns += np.where(done, 0.0, reward)
            done |= term | trunc
    return returns.tolist()
