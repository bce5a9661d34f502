"""Minari interop, both ways, through Minari's public API only.

Export writes a real Minari dataset with ``minari.create_dataset_from_buffers``;
import reads any local Minari dataset with a discrete action space through
``minari.load_dataset`` and flattens its episodes into offbench's arrays.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np

from offbench.data.dataset import Dataset
from offbench.data.integrity import check_dataset
from offbench.errors import OffbenchError

_MINARI_META = ("algorithm_name", "author", "author_email", "code_permalink", "description")


def minari_root() -> Path:
    """Where Minari keeps local datasets (``MINARI_DATASETS_PATH`` or ~/.minari/datasets)."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def local_minari_ids() -> list[str]:
    import minari

    try:
        return sorted(minari.list_local_datasets().keys())
    except Exception:  # a broken foreign dataset must not break offbench's listing
        return []


def export_to_minari(ds: Dataset, minari_id: str | None = None) -> str:
    """Write ``ds`` as a Minari dataset; returns the Minari id."""
    import minari
    from minari.data_collector import EpisodeBuffer

    target = minari_id or ds.id
    if target in local_minari_ids():
        raise OffbenchError(
            f"Minari dataset {target} already exists; pass another id with --minari-id "
            f"or remove it with `minari delete {target}`"
        )
    buffers = []
    for i, (s, e) in enumerate(zip(ds.episode_starts, ds.episode_ends, strict=True)):
        # Minari episodes carry T+1 observations: the final one is the last next_obs.
        obs = np.concatenate([ds.observations[s:e], ds.next_observations[e - 1 : e]])
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=obs,
                actions=ds.actions[s:e],
                rewards=ds.rewards[s:e].tolist(),
                terminations=ds.terminations[s:e].tolist(),
                truncations=ds.truncations[s:e].tolist(),
            )
        )
    meta = ds.metadata
    env_id = meta.get("env_id")
    refs = {}
    if ds.ref_min_score is not None and ds.ref_max_score is not None:
        refs = {"ref_min_score": float(ds.ref_min_score), "ref_max_score": float(ds.ref_max_score)}
    with warnings.catch_warnings():
        # Minari warns when no contact e-mail or separate eval env is given; neither applies.
        warnings.filterwarnings("ignore", message=".*(author_email|eval_env).*")
        _create(minari, target, buffers, env_id, ds, meta, refs)
    return target


def _create(minari, target, buffers, env_id, ds, meta, refs) -> None:
    minari.create_dataset_from_buffers(
        dataset_id=target,
        buffer=buffers,
        env=env_id if env_id else None,
        observation_space=ds.observation_space,
        action_space=ds.action_space,
        algorithm_name=meta.get("algorithm_name") or "unknown",
        code_permalink=meta.get("code_permalink"),
        author=meta.get("author") or "offbench",
        description=meta.get("description") or f"Exported by offbench from {ds.id}",
        **refs,
    )


def load_minari(minari_id: str) -> Dataset:
    """Load a local Minari dataset into offbench's flat view."""
    import minari

    try:
        mds = minari.load_dataset(minari_id)
    except Exception as exc:
        raise OffbenchError(f"could not open Minari dataset {minari_id}: {exc}") from None
    if not isinstance(mds.action_space, gym.spaces.Discrete):
        raise OffbenchError(
            f"Minari dataset {minari_id} has action space {mds.action_space}, not Discrete; "
            "offbench handles discrete-action datasets only"
        )
    if not isinstance(mds.observation_space, gym.spaces.Box):
        raise OffbenchError(
            f"Minari dataset {minari_id} has observation space {mds.observation_space}; "
            "offbench needs a flat Box observation space"
        )
    obs, nxt, act, rew, term, trunc, starts = [], [], [], [], [], [], []
    n = 0
    for ep in mds.iterate_episodes():
        o = np.asarray(ep.observations, dtype=np.float32)
        t = len(ep.actions)
        obs.append(o[:-1])
        nxt.append(o[1:])
        act.append(np.asarray(ep.actions, dtype=np.int64).reshape(t))
        rew.append(np.asarray(ep.rewards, dtype=np.float32))
        term.append(np.asarray(ep.terminations, dtype=bool))
        trunc.append(np.asarray(ep.truncations, dtype=bool))
        starts.append(n)
        n += t
    if n == 0:
        raise OffbenchError(f"Minari dataset {minari_id} holds no transitions")
    info = mds.storage.metadata
    meta = {k: info[k] for k in _MINARI_META if info.get(k) is not None}
    for k in ("ref_min_score", "ref_max_score"):
        if info.get(k) is not None:
            meta[k] = float(info[k])
    spec = mds.spec.env_spec if hasattr(mds, "spec") else None
    if spec is not None:
        meta["env_id"] = spec.id
        meta["env_spec"] = spec.to_json()
    meta["source"] = f"minari:{minari_id}"
    ds = Dataset(
        id=minari_id,
        observations=np.concatenate(obs),
        actions=np.concatenate(act),
        rewards=np.concatenate(rew),
        next_observations=np.concatenate(nxt),
        terminations=np.concatenate(term),
        truncations=np.concatenate(trunc),
        episode_starts=np.asarray(starts, dtype=np.int64),
        observation_space=mds.observation_space,
        action_space=mds.action_space,
        metadata=meta,
    )
    check_dataset(ds)
    return ds
