"""Greedy evaluation on seeded, vectorized Gymnasium envs."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import torch

from offbench.envs import check_env_id  # also registers the grid world
from offbench.errors import AgentOutputError, OffbenchError, did_you_mean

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
    check_env_id(env_id)  # a `module:Env` id would make Gymnasium import that module
    try:
        envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync", **kwargs)
    except gym.error.Error as exc:
        hint = did_you_mean(env_id, gym.registry.keys())
        raise OffbenchError(f"cannot make evaluation env '{env_id}' ({exc}).{hint}") from None
    except (TypeError, ValueError) as exc:  # the dataset's env_spec kwargs, refused by the env
        raise OffbenchError(f"cannot make evaluation env '{env_id}' with the dataset's env_spec "
                            f"kwargs {sorted(kwargs)} ({str(exc)[:200]}); re-collect the "
                            "dataset or fix its env_spec") from None
    if not isinstance(envs.single_observation_space, gym.spaces.Box | gym.spaces.Discrete):
        # A Minari dataset with Dict observations loads flattened, but its env still emits
        # Dicts: the agent would see another observation than it trained on.
        envs.close()
        raise OffbenchError(
            f"{env_id} emits {type(envs.single_observation_space).__name__} observations; "
            "offbench evaluates on envs that emit one array (for MiniGrid: the "
            "offbench/MiniGrid-*-image-v0 envs and their datasets)")
    return envs


def evaluate(agent, envs: gym.vector.VectorEnv, seed: int, who: str = "the agent"
             ) -> list[float]:
    """Return of the first episode of every sub-env, acting greedily with ``agent.act``.

    Sub-env i is reset with ``seed + i``, so repeated evaluations are comparable.
    Actions for all sub-envs come from one batched ``agent.act`` per step; a finished
    sub-env is no longer stepped. An action outside the action space stops the
    evaluation with one line naming ``who`` (the agent) and the action.
    """
    return _rollout(agent.act, envs, [seed + i for i in range(envs.num_envs)], who)


def evaluate_stacked(agent, envs: gym.vector.VectorEnv, seeds: list[int],
                     who: str = "the agent") -> list[list[float]]:
    """:func:`evaluate` for every seed of a stacked agent at once, in one vector env.

    ``envs`` holds ``len(seeds) * E`` sub-envs; seed k's block of E is reset with
    ``seeds[k] + i`` exactly as its own evaluation would be, and acted on by slice k.
    """
    per = envs.num_envs // len(seeds)

    def act(obs):
        return agent.act(obs.reshape(len(seeds), per, *obs.shape[1:])).reshape(-1)

    returns = _rollout(act, envs, [s + i for s in seeds for i in range(per)], who)
    return [returns[k * per:(k + 1) * per] for k in range(len(seeds))]


def checked_actions(actions, space: gym.Space, count: int, who: str) -> np.ndarray:
    """``act``'s output for ``count`` observations as a numpy array, or one line naming
    ``who`` and the first action outside a Discrete ``space`` (the env would assert)."""
    actions = actions.cpu().numpy() if isinstance(actions, torch.Tensor) else np.asarray(actions)
    if actions.shape != (count,):
        raise AgentOutputError(
            f"{who} returned actions of shape {actions.shape} for {count} observations; its "
            "act must return one action per observation")
    if isinstance(space, gym.spaces.Discrete):
        low, high = int(space.start), int(space.start + space.n)
        for a in actions.tolist():
            if not (isinstance(a, int | float) and math.isfinite(a) and a == int(a)
                    and low <= a < high):
                raise AgentOutputError(
                    f"{who} returned action {a!r}, outside the action space {space} "
                    f"(actions {low} to {high - 1}); fix its act")
    return actions


def _rollout(act, envs: gym.vector.VectorEnv, reset_seeds: list[int],
             who: str = "the agent") -> list[float]:
    """First-episode returns of every sub-env, one batched ``act`` per step for all."""
    subs = getattr(envs, "envs", None)
    if subs is None:
        return _rollout_vector(act, envs, reset_seeds, who)
    # A sync vector env's own step also steps finished sub-envs and merges info dicts;
    # stepping only the live sub-envs directly is ~2x faster with the same episodes.
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(subs, reset_seeds, strict=True)])
    returns = np.zeros(len(subs), dtype=np.float64)
    live = list(range(len(subs)))
    with torch.inference_mode():
        while live:
            actions = checked_actions(act(obs), envs.single_action_space, len(subs), who)
            still = []
            for i in live:
                o, reward, term, trunc, _ = subs[i].step(int(actions[i]))
                obs[i] = o
                returns[i] += reward
                if not (term or trunc):
                    still.append(i)
            live = still
    return returns.tolist()


def _rollout_vector(act, envs: gym.vector.VectorEnv, reset_seeds: list[int], who: str
                    ) -> list[float]:
    n = envs.num_envs
    obs, _ = envs.reset(seed=reset_seeds)
    returns = np.zeros(n, dtype=np.float64)
    done = np.zeros(n, dtype=bool)
    with torch.inference_mode():
        while not done.all():
            actions = checked_actions(act(obs), envs.single_action_space, n, who)
            obs, reward, term, trunc, _ = envs.step(np.asarray(actions, dtype=np.int64))
            returns += np.where(done, 0.0, reward)
            done |= term | trunc
    return returns.tolist()
