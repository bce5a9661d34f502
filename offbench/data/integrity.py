"""The content checks every dataset passes: before it is written, at install and at load.

:func:`check_arrays` checks flat arrays against the declared spaces; the file-level
checks (storage, sizes, metadata) that come before it live in
:func:`offbench.data.hdf5.read_checked`. :func:`check_dataset` checks a loaded
``Dataset`` (after a Minari import, and in tests).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from offbench.errors import DamagedDataError

_KINDS = {
    "observations": ("fiub", "numbers"),
    "final_observations": ("fiub", "numbers"),
    "actions": ("iu", "integers"),
    "rewards": ("fiu", "numbers"),
    "terminations": ("b", "booleans"),
    "truncations": ("b", "booleans"),
    "episode_starts": ("iu", "integers"),
}


def check_arrays(
    arrays: dict[str, np.ndarray],
    observation_space: gym.spaces.Space,
    action_space: gym.spaces.Space,
    where: str = "dataset",
) -> None:
    """Raise ``DamagedDataError`` naming the first inconsistency in the flat arrays."""
    if not isinstance(action_space, gym.spaces.Discrete):
        raise DamagedDataError(
            f"{where}: action space {action_space} is not Discrete; offbench handles "
            "discrete-action datasets only"
        )
    _check_dtypes(arrays, where)
    obs, act = arrays["observations"], arrays["actions"]
    n = act.shape[0] if act.ndim == 1 else 0
    if n == 0:
        raise DamagedDataError(f"{where}: it holds no transitions (actions must be 1-d)")
    for name in ("observations", "rewards", "terminations", "truncations"):
        if arrays[name].shape[0] != n or (name != "observations" and arrays[name].ndim != 1):
            raise DamagedDataError(
                f"{where}: {name} has shape {arrays[name].shape}, actions has {n} rows"
            )
    lo, hi = int(action_space.start), int(action_space.start + action_space.n)
    if act.min() < lo or act.max() >= hi:
        raise DamagedDataError(f"{where}: actions outside the action space [{lo}, {hi})")
    if not np.all(np.isfinite(arrays["rewards"])):
        raise DamagedDataError(f"{where}: rewards contain NaN or inf")
    _check_observations(obs, arrays["final_observations"], observation_space, where)
    _check_episodes(arrays, n, where)


def _check_dtypes(arrays: dict[str, np.ndarray], where: str) -> None:
    for name, (kinds, words) in _KINDS.items():
        if name not in arrays:
            raise DamagedDataError(f"{where}: the {name} array is missing")
        a = arrays[name]
        if not isinstance(a, np.ndarray) or a.dtype.kind not in kinds:
            dtype = getattr(a, "dtype", type(a).__name__)
            raise DamagedDataError(f"{where}: {name} are {dtype}, expected {words}")


def _check_observations(obs, finals, space: gym.spaces.Space, where: str) -> None:
    if not np.all(np.isfinite(obs)) or not np.all(np.isfinite(finals)):
        raise DamagedDataError(f"{where}: observations contain NaN or inf")
    shape = tuple(space.shape or ())
    if obs.shape[1:] != shape or finals.shape[1:] != shape:
        raise DamagedDataError(
            f"{where}: observations have shape {obs.shape[1:]}, the space says {shape}"
        )
    if isinstance(space, gym.spaces.Box):
        low = np.broadcast_to(space.low, shape)
        high = np.broadcast_to(space.high, shape)
        for name, a in (("observations", obs), ("final observations", finals)):
            if np.any(a < low - 1e-6) or np.any(a > high + 1e-6):
                raise DamagedDataError(f"{where}: {name} fall outside the observation space")
    elif isinstance(space, gym.spaces.Discrete):
        lo, hi = int(space.start), int(space.start + space.n)
        for a in (obs, finals):
            if a.dtype.kind not in "iu" or a.min() < lo or a.max() >= hi:
                raise DamagedDataError(f"{where}: observations outside the space [{lo}, {hi})")


def _check_episodes(arrays: dict[str, np.ndarray], n: int, where: str) -> None:
    starts, finals = arrays["episode_starts"], arrays["final_observations"]
    e = starts.shape[0] if starts.ndim == 1 else 0
    # Compared before any cast: a uint64 start above 2**63 must not wrap to a small one.
    if e == 0 or starts[0] != 0 or starts.max() >= n:
        raise DamagedDataError(f"{where}: episode starts are not strictly increasing from 0")
    starts = starts.astype(np.int64)
    if np.any(np.diff(starts) <= 0):
        raise DamagedDataError(f"{where}: episode starts are not strictly increasing from 0")
    if finals.shape[0] != e:
        raise DamagedDataError(f"{where}: {finals.shape[0]} final observations for {e} episodes")
    ends = np.append(starts[1:], n) - 1
    done = arrays["terminations"] | arrays["truncations"]
    if not np.all(done[ends]):
        raise DamagedDataError(f"{where}: an episode ends without a termination or truncation")
    inner = np.ones(n, dtype=bool)
    inner[ends] = False
    if np.any(done[inner]):
        raise DamagedDataError(f"{where}: a termination or truncation falls inside an episode")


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
        raise DamagedDataError(f"{ds.id}: next observations disagree with the following step")
