"""One integrity checker for datasets, used on every write and reused by the tests."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from offbench.errors import OffbenchError


def check_arrays(
    arrays: dict[str, np.ndarray],
    observation_space: gym.spaces.Space,
    action_space: gym.spaces.Space,
    where: str = "dataset",
) -> None:
    """Raise ``OffbenchError`` naming the first inconsistency in the flat arrays."""
    if not isinstance(action_space, gym.spaces.Discrete):
        raise OffbenchError(
            f"{where}: action space {action_space} is not Discrete; offbench handles "
            "discrete-action datasets only"
        )
    obs, act = arrays["observations"], arrays["actions"]
    rew, term, trunc = arrays["rewards"], arrays["terminations"], arrays["truncations"]
    starts, finals = arrays["episode_starts"], arrays["final_observations"]
    n = act.shape[0]
    if n == 0:
        raise OffbenchError(f"{where}: it holds no transitions")
    for name, a in (
        ("observations", obs),
        ("rewards", rew),
        ("terminations", term),
        ("truncations", trunc),
    ):
        if a.shape[0] != n:
            raise OffbenchError(f"{where}: {name} has {a.shape[0]} rows, actions has {n}")
    if not np.issubdtype(act.dtype, np.integer):
        raise OffbenchError(f"{where}: actions are {act.dtype}, expected integers")
    lo, hi = int(action_space.start), int(action_space.start + action_space.n)
    if act.min() < lo or act.max() >= hi:
        raise OffbenchError(f"{where}: actions outside the action space [{lo}, {hi})")
    if not np.all(np.isfinite(rew)):
        raise OffbenchError(f"{where}: rewards contain NaN or inf")
    if not np.all(np.isfinite(obs)) or not np.all(np.isfinite(finals)):
        raise OffbenchError(f"{where}: observations contain NaN or inf")
    shape = tuple(observation_space.shape or ())
    if obs.shape[1:] != shape or finals.shape[1:] != shape:
        raise OffbenchError(
            f"{where}: observations have shape {obs.shape[1:]}, the space says {shape}"
        )
    if isinstance(observation_space, gym.spaces.Box):
        low = np.broadcast_to(observation_space.low, shape)
        high = np.broadcast_to(observation_space.high, shape)
        for name, a in (("observations", obs), ("final observations", finals)):
            if np.any(a < low - 1e-6) or np.any(a > high + 1e-6):
                raise OffbenchError(f"{where}: {name} fall outside the observation space")
    e = starts.shape[0]
    if e == 0 or starts[0] != 0 or np.any(np.diff(starts) <= 0) or starts[-1] >= n:
        raise OffbenchError(f"{where}: episode starts are not strictly increasing from 0")
    if finals.shape[0] != e:
        raise OffbenchError(f"{where}: {finals.shape[0]} final observations for {e} episodes")
    ends = np.append(starts[1:], n) - 1
    done = term | trunc
    if not np.all(done[ends]):
        raise OffbenchError(f"{where}: an episode ends without a termination or truncation")
    inner = np.ones(n, dtype=bool)
    inner[ends] = False
    if np.any(done[inner]):
        raise OffbenchError(f"{where}: a termination or truncation falls inside an episode")


def check_dataset(ds) -> None:
    """Check a loaded ``Dataset`` (used by tests and after Minari imports)."""
    check_arrays(
        {
            "observations": ds.observations,
            "actions": ds.actions,
            "rewards": ds.rewards,
            "terminations": ds.terminations,
            "truncations": ds.truncations,
            "episode_starts": ds.episode_starts,
            "final_observations": ds.final_observations,
        },
        ds.observation_space,
        ds.action_space,
        where=ds.id,
    )
    ends = ds.episode_ends
    inner = np.ones(len(ds), dtype=bool)
    inner[ends - 1] = False
    idx = np.flatnonzero(inner)
    if not np.array_equal(ds.next_observations[idx], ds.observations[idx + 1]):
        raise OffbenchError(f"{ds.id}: next observations disagree with the following step")
