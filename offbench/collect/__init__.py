"""Data collection: behaviour policies registered by name, recorded into the store.

Everything that can be known before the first env step is checked first, in milliseconds:
the id, the seed, the step budget, the options, whether the store can be written, and
whether the recorded arrays fit in memory, under the dataset size cap and on the disk.
"""

from __future__ import annotations

import errno
import importlib
import os
import re
import resource
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from offbench import fs
from offbench.collect.options import options_of, parse_options
from offbench.collect.recorder import EpisodeRecorder
from offbench.collect.refscores import reference_scores
from offbench.data import store
from offbench.data.hdf5 import MAX_BYTES_ENV, max_dataset_bytes
from offbench.data.ids import parse_id
from offbench.envs import MINIGRID_VARIANTS, make_env
from offbench.envs.extras import extra_versions
from offbench.errors import InvalidInputError, OffbenchError, UnknownIdError, did_you_mean

# name -> "module:function" (Gymnasium-style entry points, imported lazily).
POLICIES: dict[str, str] = {
    "random": "offbench.collect.policies:random_policy",
    "dqlrnd": "offbench.collect.dqlrnd:collect_dqlrnd",
    "expert": "offbench.collect.dqlrnd:collect_expert",
    "medium": "offbench.collect.dqlrnd:collect_medium",
    "gridworld-uniform": "offbench.collect.gridworld_uniform:collect_gridworld_uniform",
    "gridworld-coverage": "offbench.collect.gridworld_coverage:collect_gridworld_coverage",
    "gridworld-noisy-expert":
        "offbench.collect.gridworld_coverage:collect_gridworld_noisy_expert",
}
MAX_SEED = 2**32 - 1
# Python-object bytes per recorded step besides the observation itself: the list slots,
# the reward float and the observation array's header (measured: ~170 B on CPython 3.11).
_RECORDER_OVERHEAD = 200
# Space errors a write can end in: the disk, the quota, or a file size limit.
_SPACE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


def get_policy(name: str) -> Callable:
    if name not in POLICIES:
        raise UnknownIdError(
            f"unknown policy '{name}'.{did_you_mean(name, POLICIES)} "
            f"Available: {', '.join(sorted(POLICIES))}"
        )
    module, attr = POLICIES[name].split(":")
    return getattr(importlib.import_module(module), attr)


def _reference_scores(env_id: str) -> dict[str, Any]:
    """Reference scores for envs offbench documents; none (raw returns) for others,
    since a made-up expert score would make normalized scores meaningless."""
    try:
        return reference_scores(env_id)
    except OffbenchError:
        return {}


def check_request(steps: Any, seed: Any, dataset_id: str) -> str:
    """The canonical id, if the budget, seed and id are usable and nothing is at the id."""
    if not isinstance(steps, int) or isinstance(steps, bool) or steps <= 0:
        raise InvalidInputError(f"--steps must be a positive number of env steps, got {steps}")
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= MAX_SEED:
        raise InvalidInputError(f"--seed must be an integer from 0 to {MAX_SEED}, got {seed}")
    did = str(parse_id(dataset_id))
    # Fail before spending the budget: an existing version (or a damaged folder at its
    # path) is never replaced, and we cannot know the content before collecting it.
    store.check_target(did)
    return did


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**27 else f"{n / 2**20:.1f} MiB"


def check_resources(steps: int, env, opts: Any, store_root: Path) -> None:
    """Refuse a budget whose arrays would not fit: the dataset size cap that loading
    enforces, the memory the recorder (and a replay buffer) needs, and the disk."""
    shape = env.observation_space.shape or ()
    itemsize = np.dtype(env.observation_space.dtype or np.float32).itemsize
    obs_bytes = int(np.prod(shape, dtype=np.int64)) * max(4, itemsize)
    # observations (float32) + action int64 + reward float32 + two flags, per step
    raw = steps * (int(np.prod(shape, dtype=np.int64)) * 4 + 14)
    cap = max_dataset_bytes()
    if raw > cap:
        raise InvalidInputError(
            f"--steps {steps} would make a dataset of {_gib(raw)} uncompressed, over the "
            f"{_gib(cap)} that loading accepts; collect fewer steps, or raise {MAX_BYTES_ENV}"
        )
    # the recorder's per-step objects, then the contiguous arrays and a copy for the digest
    need = steps * (obs_bytes + _RECORDER_OVERHEAD) + 2 * raw
    replay = getattr(opts, "replay_bytes", None)
    need += replay(obs_bytes, steps) if replay else 0
    avail = fs.available_memory()
    if avail is not None and need > avail:
        most = max(1, int(steps * avail / need))
        raise InvalidInputError(
            f"--steps {steps} needs about {_gib(need)} of memory, but {_gib(avail)} is "
            f"available; collect at most about {most} steps, or free some memory"
        )
    # gzip rarely shrinks float observations 4x: below a quarter of the raw size the file
    # cannot fit, and a failed HDF5 write is far worse than a refusal now
    free = shutil.disk_usage(store_root).free
    if free < raw // 4 + (64 << 10):
        raise InvalidInputError(
            f"the store's disk ({store_root}) has {_gib(free)} free, but this dataset needs "
            f"up to {_gib(raw)}; free some disk space or point OFFBENCH_HOME elsewhere"
        )
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY and limit < raw // 4:
        raise InvalidInputError(
            f"the file size limit (ulimit -f) is {_gib(limit)}, but this dataset needs up to "
            f"{_gib(raw)}; raise the limit (ulimit -f unlimited) or collect fewer steps"
        )


def _space_errno(exc: OSError) -> int | None:
    """The errno of a failed write: h5py reports HDF5's as text ('errno = 28')."""
    if exc.errno is not None:
        return exc.errno
    found = re.search(r"errno = (\d+)", str(exc))
    return int(found.group(1)) if found else None


class WriteFailedError(OffbenchError):
    """The dataset could not be written (disk full, quota, file size limit).

    After a failed write, HDF5 keeps the half-written file's ids open, and freeing them at
    interpreter exit can crash (h5py 3.16: a segfault after pages of dealloc errors); the
    CLI therefore exits at once after saying so.
    """


def _install(did: str, recorder: EpisodeRecorder, env, meta: dict[str, Any]) -> None:
    """Write the dataset through the store; a full disk is one line, nothing installed."""
    arrays = recorder.arrays()
    # h5py reports each failed free of the broken file's ids (an unraisable error, and a
    # traceback through sys.excepthook); they restate the error below, so they are held
    # back, and passed on only if the write went through after all.
    held: list[tuple[Callable, tuple]] = []
    hooks = sys.unraisablehook, sys.excepthook
    sys.unraisablehook = lambda *a: held.append((hooks[0], a))
    sys.excepthook = lambda *a: held.append((hooks[1], a))
    try:
        store.write_dataset(did, arrays, observation_space=env.observation_space,
                            action_space=env.action_space, metadata=meta)
    except OSError as exc:
        code = _space_errno(exc)
        if code not in _SPACE_ERRNOS:
            raise
        raise WriteFailedError(
            f"writing {did} failed: {os.strerror(code)} (the store is at "
            f"{store.datasets_root()}); free some disk space (or raise the file size limit) "
            "and collect again; nothing was installed"
        ) from None
    finally:
        sys.unraisablehook, sys.excepthook = hooks
    for hook, args in held:
        hook(*args)


def _metadata(env, policy: str, seed: int, command: str, recipe: dict) -> dict[str, Any]:
    """Minari's field names, the provenance (the exact command), and reference scores."""
    meta = {
        "env_id": env.spec.id,
        "env_spec": env.spec.to_json(),
        "algorithm_name": recipe.get("algorithm_name", policy),
        "code_permalink": "https://github.com/offbench/offbench",
        "author": "offbench",
        "policy": policy,
        "seed": seed,
        "recipe": {"command": command, **recipe},
    }
    extra = extra_versions(env.spec.id)
    if extra:  # the env's own package (MinAtar) beside offbench's, for its provenance
        meta["versions"] = {**store.package_versions(), **extra}
    meta.update(_reference_scores(env.spec.id))
    return meta


def _check_flat_space(env) -> None:
    """Datasets hold one Box array per observation. A Dict space (MiniGrid's own) is
    refused, naming offbench's image-only variant where there is one; so is a Discrete
    one: its state index would be recorded, and learned from, as one number, with no
    stated encoding, and evaluation re-makes the raw env."""
    space = env.observation_space
    if isinstance(space, gymnasium.spaces.Box):
        return

    env.close()
    if isinstance(space, gymnasium.spaces.Discrete):
        raise InvalidInputError(
            f"{env.spec.id} has observation space {space}, a state index; offbench collects "
            "Box observations only; register a variant that emits a one-hot Box (gymnasium."
            "wrappers.FlattenObservation does) and collect on it"
        )
    ours = [k for k, (v, _) in MINIGRID_VARIANTS.items() if v == env.spec.id]
    hint = (f"collect on {ours[0]}, its symbolic image alone" if ours else
            "wrap the env so it emits one array (e.g. minigrid.wrappers.ImgObsWrapper) and "
            "register it with Gymnasium")
    raise InvalidInputError(
        f"{env.spec.id} has observation space {type(space).__name__}, not a Box array; "
        f"{hint}"
    )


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
    did = check_request(steps, seed, dataset_id)
    fn = get_policy(policy)
    given = parse_options(policy, options_of(fn), options or {})
    env = make_env(env_id)
    _check_flat_space(env)
    recorder = EpisodeRecorder()
    episodes = 0

    def on_episode(ret: float) -> None:
        nonlocal episodes
        episodes += 1
        if on_step is not None:
            on_step(recorder.num_steps, episodes, ret)

    try:
        opts = options_of(fn).resolve(env.spec.id, given)
        check_resources(steps, env, opts, store.check_writable())
        recipe = fn(env, steps, seed, recorder, on_episode, opts)
    finally:
        env.close()
    if on_step is not None:
        on_step(recorder.num_steps, episodes, None)
    command = (f"offbench collect --env {env_id} --policy {policy} --steps {steps} "
               f"--seed {seed} --id {did}"
               + "".join(f" --opt {k}={v}" for k, v in sorted((options or {}).items())))
    meta = _metadata(env, policy, seed, command, recipe)
    meta.update(metadata or {})
    _install(did, recorder, env, meta)
    return did
