"""The content checks every dataset passes: before it is written, at install and at load.

:func:`check_arrays` checks flat arrays against the declared spaces; the file-level
checks (storage, sizes, metadata) that come before it live in
:func:`offbench.data.hdf5.read_checked`, which runs :func:`check_metadata` on what the
file says about itself. :func:`check_dataset` checks a loaded ``Dataset`` (after a
Minari import, and in tests).
"""

from __future__ import annotations

import functools
import inspect
import json
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import load_env_creator

from offbench.data.dataset import check_env_fields
from offbench.errors import DamagedDataError

REF_SCORES = ("ref_min_score", "ref_max_score")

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


def check_metadata(meta: dict[str, Any], where: str) -> None:
    """What evaluation and the tables later read off a dataset's metadata, refused now
    (one line naming the field) rather than as a traceback then: env ids that would
    import a module, env_spec kwargs the env's constructor does not take or a
    ``render_mode`` (a mirror must not open windows on the user's screen), and reference
    scores that are not finite numbers (the normalized score divides by them)."""
    check_env_fields(meta, where)
    for key in REF_SCORES:
        value = meta.get(key)
        if value is not None and not _finite_number(value):
            raise DamagedDataError(f"{where}: {key} is {str(value)[:80]!r}, not a finite "
                                   "number; offbench refuses it")
    _check_env_kwargs(meta, where)


def _finite_number(value: Any) -> bool:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int too big for a float
        return False


def _check_env_kwargs(meta: dict[str, Any], where: str) -> None:
    spec = meta.get("env_spec")
    spec = json.loads(spec) if isinstance(spec, str) else spec  # check_env_fields parsed it
    kwargs = spec.get("kwargs") if isinstance(spec, dict) else None
    if kwargs is None:
        return
    if not isinstance(kwargs, dict):
        raise DamagedDataError(f"{where}: env_spec kwargs is a JSON {type(kwargs).__name__}, "
                               "not an object")
    if kwargs.get("render_mode") is not None:  # null is what no render mode records
        raise DamagedDataError(f"{where}: env_spec kwargs render_mode "
                               f"{str(kwargs['render_mode'])[:40]!r}: a dataset may not set how "
                               "its env renders; offbench refuses it")
    env_id = meta.get("env_id") or spec.get("id")  # the one evaluation makes (env_id_of)
    registered = gym.registry.get(env_id) if isinstance(env_id, str) else None
    if registered is None:
        return  # not registered here: evaluation refuses the id itself
    for key, value in kwargs.items():
        if key in _MAKE_OWN:
            raise DamagedDataError(f"{where}: env_spec kwargs {key!r} is gymnasium.make's own "
                                   "(how evaluation builds the env), not the env's; offbench "
                                   "refuses it")
        if key in registered.kwargs and value != _as_json(registered.kwargs[key]):
            raise DamagedDataError(
                f"{where}: env_spec kwargs {key} = {str(value)[:40]!r}, but {env_id} is "
                f"registered with {registered.kwargs[key]!r} (another env under its id); "
                "offbench refuses it")
    accepted = _constructor_arguments(env_id)
    unknown = sorted(set(kwargs) - accepted - {"render_mode"}) if accepted is not None else []
    if unknown:
        raise DamagedDataError(
            f"{where}: env_spec kwargs {unknown[0][:40]!r} is not an argument of {env_id} "
            f"(it takes {', '.join(sorted(accepted)) or 'none'}); offbench refuses it")


def _as_json(value: Any) -> Any:
    """A registered value as the dataset's JSON records it (a tuple as a list)."""
    try:
        return json.loads(json.dumps(value))
    except (TypeError, ValueError):
        return value


# Keywords gymnasium.make and make_vec consume themselves instead of passing them to the
# env: a dataset's kwargs naming one would change how evaluation builds and wraps the env
# (its time limit, its vector env's options, wrappers to call).
_MAKE_OWN = frozenset(p.name for f in (gym.make, gym.make_vec)
                      for p in inspect.signature(f).parameters.values()
                      if p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD and p.name != "id")


@functools.lru_cache(maxsize=64)
def _constructor_arguments(env_id: str) -> frozenset[str] | None:
    """The keyword arguments the registered env's constructor takes; None where that
    cannot be told (an id not registered here, an extra not installed, ``**kwargs``):
    evaluation then makes the env and words its refusal itself."""
    spec = gym.registry.get(env_id)
    if spec is None or spec.entry_point is None:
        return None
    try:  # the registry's own entry point, never a module the dataset names
        creator = (load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str)
                   else spec.entry_point)
        params = inspect.signature(creator).parameters.values()
    except Exception:  # noqa: BLE001 (a missing extra raises gym's own errors, not ImportError)
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    return frozenset(p.name for p in params if p.kind in (
        inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY))


def check_dataset(ds) -> None:
    """Check a loaded ``Dataset`` (used by tests and after Minari imports)."""
    check_metadata(ds.metadata, ds.id)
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
