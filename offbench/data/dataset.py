"""The in-memory dataset: flat transition arrays plus episode boundaries.

This is the one Q-learning view offbench uses everywhere. Unlike D4RL's
``qlearning_dataset`` it keeps the last transition of every episode, its
``next_observations`` are exact at episode ends (taken from the stored final
observation, not from the next episode's first step), and ``terminations`` is the
only "done" signal: a time-limit truncation is not the end of the MDP, so targets
bootstrap through it.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from offbench.errors import DamagedDataError

_ENV_ID = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_./\-]{0,199}$")


@dataclass
class Dataset:
    """Flat transitions of a discrete-action dataset.

    Arrays share their first axis N (transitions); ``episode_starts`` holds the
    index of each episode's first transition (E entries, ascending, first is 0).
    """

    id: str
    observations: np.ndarray  # (N, *obs_shape) float32, or native ints (uint8 images)
    actions: np.ndarray  # (N,) int64
    rewards: np.ndarray  # (N,) float32
    next_observations: np.ndarray  # (N, *obs_shape), the dtype of observations
    terminations: np.ndarray  # (N,) bool
    truncations: np.ndarray  # (N,) bool
    episode_starts: np.ndarray  # (E,) int64
    observation_space: gym.spaces.Space
    action_space: gym.spaces.Discrete
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Whoever later makes the env (evaluation, Q-error) reads these fields; no
        # Dataset, from the store, Minari or elsewhere, may carry one that imports.
        check_env_fields(self.metadata, self.id)

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.episode_starts.shape[0])

    @property
    def num_actions(self) -> int:
        return int(self.action_space.n)

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return tuple(self.observations.shape[1:])

    @property
    def episode_ends(self) -> np.ndarray:
        """Index one past the last transition of each episode."""
        return np.append(self.episode_starts[1:], len(self)).astype(np.int64)

    @property
    def episode_lengths(self) -> np.ndarray:
        return self.episode_ends - self.episode_starts

    @property
    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of every episode, vectorized."""
        return np.add.reduceat(self.rewards.astype(np.float64), self.episode_starts)

    @property
    def time_limit(self) -> int | None:
        """The env's ``max_episode_steps`` as recorded in ``env_spec``, if any."""
        spec = self.metadata.get("env_spec")
        try:
            spec = json.loads(spec) if isinstance(spec, str) else spec
        except (ValueError, RecursionError):
            return None
        limit = spec.get("max_episode_steps") if isinstance(spec, dict) else None
        return limit if isinstance(limit, int) and not isinstance(limit, bool) else None

    @property
    def episode_complete(self) -> np.ndarray:
        """Per episode: whether it ended by termination or by the env's time limit.

        Not a flag test alone: offbench's recorder marks the episode that a collection
        budget cuts as truncated (the MDP goes on), so a truncation counts as the time
        limit's only at (or past) ``time_limit`` steps; with no known limit, any truncation.
        """
        last = self.episode_ends - 1
        timed_out = self.truncations[last]
        if self.time_limit is not None:
            timed_out = timed_out & (self.episode_lengths >= self.time_limit)
        return self.terminations[last] | timed_out

    def episode_summary(self) -> dict[str, Any]:
        """Returns over complete episodes, with the episode a collection budget cut apart.

        The cut episode is the last one when it is incomplete and no earlier one is: the
        budget stopped a trajectory. Incomplete episodes elsewhere mean the data is not
        whole trajectories (one-step samples, slices); they are counted as fragments.
        """
        complete = self.episode_complete
        rets, lengths = self.episode_returns, self.episode_lengths
        cut: list[dict[str, Any]] = []
        if complete.size and not complete[-1] and complete[:-1].all():
            cut = [{"episode": self.num_episodes - 1, "length": int(lengths[-1]),
                    "return": float(rets[-1])}]
        done = rets[complete]
        stats = ({"mean_return": float(done.mean()), "min_return": float(done.min()),
                  "max_return": float(done.max())} if done.size
                 else dict.fromkeys(("mean_return", "min_return", "max_return")))
        return {"complete_episodes": int(complete.sum()), **stats, "cut_episodes": cut,
                "fragment_episodes": int((~complete).sum()) - len(cut),
                "time_limit": self.time_limit}

    @property
    def final_observations(self) -> np.ndarray:
        return self.next_observations[self.episode_ends - 1]

    @property
    def sha256(self) -> str | None:
        return self.metadata.get("sha256")

    @property
    def ref_min_score(self) -> float | None:
        return self.metadata.get("ref_min_score")

    @property
    def ref_max_score(self) -> float | None:
        return self.metadata.get("ref_max_score")

    def normalize_score(self, ret: float | np.ndarray) -> float | np.ndarray | None:
        """D4RL's 100 * (R - R_random) / (R_expert - R_random); None without references."""
        lo, hi = self.ref_min_score, self.ref_max_score
        if lo is None or hi is None or hi == lo:
            return None
        return 100.0 * (np.asarray(ret, dtype=np.float64) - lo) / (hi - lo)


def native_observations(obs: np.ndarray) -> np.ndarray:
    """Observations as offbench stores them: floats as float32 (what classic-control envs
    emit), integers and booleans in their own dtype (a uint8 image stays uint8)."""
    return obs.astype(np.float32) if obs.dtype.kind == "f" else obs


def next_observations_from(
    observations: np.ndarray, final_observations: np.ndarray, episode_starts: np.ndarray
) -> np.ndarray:
    """Rebuild next observations from per-step observations and each episode's final one."""
    n = observations.shape[0]
    nxt = np.empty_like(observations)
    nxt[:-1] = observations[1:]
    ends = np.append(episode_starts[1:], n) - 1
    nxt[ends] = final_observations
    return nxt


def check_env_fields(meta: dict[str, Any], where: str) -> None:
    """``env_id`` (and ``env_spec``'s id) must be plain registry names: an id with a
    ``module:`` prefix would make Gymnasium import that module when the env is made."""
    ids = [("env_id", meta.get("env_id"))]
    spec = meta.get("env_spec")
    if spec is not None:
        try:
            parsed = json.loads(spec) if isinstance(spec, str) else spec
            ids.append(("env_spec id", parsed.get("id")))
        except (ValueError, AttributeError, RecursionError):
            raise DamagedDataError(f"{where}: env_spec is not a JSON object") from None
    for key, value in ids:
        if value is None:
            continue
        if not isinstance(value, str) or not _ENV_ID.match(value):
            module = value.split(":", 1)[0] if isinstance(value, str) and ":" in value else None
            why = f"would import the module '{module}'" if module else "is not a plain env id"
            raise DamagedDataError(
                f"{where}: {key} {str(value)[:80]!r} {why}; offbench never imports what a "
                "dataset names: refusing it"
            )
