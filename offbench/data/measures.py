"""Dataset measures after Schweighofer et al. (2022), "A Dataset Perspective on Offline
Reinforcement Learning": trajectory quality (TQ) and state-action coverage (SACo).

- **TQ** is the mean return of the dataset's complete episodes, normalized between the
  random reference (0) and the expert reference (1): the dataset's own ``ref_min_score``
  and ``ref_max_score`` (the catalog's, with their sources). It is undefined (None) where
  the episodes are not whole trajectories (one-step samples): their returns are no
  policy's return.
- **SACo** is the number of unique (state, action) pairs in the dataset divided by that
  number in a reference dataset of the same environment: the standard ``dqlrnd`` dataset
  (the DQN+RND explorer's whole replay, Schweighofer's "experience replay" reference),
  or, for an environment without one (the grid world), its full-coverage standard
  dataset (every valid pair).

Pairs are counted exactly (every pair in memory, no sketch): observations with integer
or boolean dtype (MiniGrid's images) compare by their bytes, and so do float observations
taking at most ``BINS`` values per dimension in the reference (the grid world's one-hot
and row/column encodings: finite codes of finite states). Other float observations are
continuous, where almost every state is new: each dimension is cut into ``BINS``
equal-width bins between the reference's minimum and maximum of that dimension (values
outside fall into the end bins), Schweighofer et al.'s choice of 100 bins over the
reference range; the action is never binned.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from offbench.data.catalog import load_catalog
from offbench.data.dataset import Dataset
from offbench.data.local import load_local

BINS = 100
REFERENCE_POLICY = "dqlrnd"
FIELDS = ("tq", "saco", "measures")


@dataclass(frozen=True)
class Counting:
    """How (state, action) pairs are told apart: ``low``/``high`` are None for exact
    counting, else the per-dimension range that ``bins`` equal-width bins cover."""

    low: np.ndarray | None = None
    high: np.ndarray | None = None
    bins: int = BINS

    @property
    def exact(self) -> bool:
        return self.low is None

    def describe(self) -> str:
        if self.exact:
            return "exact (observations compared value for value; the action exact)"
        return (f"binned: {self.bins} equal-width bins per observation dimension between the "
                "reference dataset's minimum and maximum (values outside in the end bins); "
                "the action exact")


def _flat(observations: np.ndarray) -> np.ndarray:
    return observations.reshape(observations.shape[0], -1)


def counting_for(reference: Dataset, bins: int = BINS) -> Counting:
    """Exact for discrete observations, else ``bins`` bins over the reference's range."""
    obs = _flat(reference.observations)
    if obs.dtype.kind != "f" or all(np.unique(col).size <= bins for col in obs.T):
        return Counting(bins=bins)
    return Counting(obs.min(axis=0).astype(np.float64), obs.max(axis=0).astype(np.float64),
                    bins)


def state_codes(observations: np.ndarray, counting: Counting) -> np.ndarray:
    """Per transition, the row that identifies its state under ``counting``."""
    obs = _flat(observations)
    if counting.exact:
        # + 0.0 turns -0.0 into 0.0: the same state must have the same bytes
        return obs + obs.dtype.type(0) if obs.dtype.kind == "f" else obs
    width = counting.high - counting.low
    scaled = (obs.astype(np.float64) - counting.low) / np.where(width > 0, width, 1.0)
    return np.clip(np.floor(scaled * counting.bins), 0, counting.bins - 1).astype(np.int16)


def unique_pairs(dataset: Dataset, counting: Counting) -> int:
    """How many distinct (state, action) pairs ``dataset`` holds under ``counting``."""
    codes = np.ascontiguousarray(state_codes(dataset.observations, counting))
    n = codes.shape[0]
    if n == 0:
        return 0
    actions = dataset.actions.astype("<i8").reshape(n, 1)
    rows = np.concatenate([codes.view(np.uint8).reshape(n, -1),
                           actions.view(np.uint8).reshape(n, -1)], axis=1)
    return int(np.unique(rows.view(np.dtype((np.void, rows.shape[1]))).ravel()).size)


def state_action_coverage(dataset: Dataset, reference: Dataset,
                          counting: Counting | None = None) -> float:
    """SACo: unique pairs of ``dataset`` over those of ``reference`` (counted alike)."""
    counting = counting_for(reference) if counting is None else counting
    return unique_pairs(dataset, counting) / unique_pairs(reference, counting)


def tq_undefined(dataset: Dataset) -> str | None:
    """Why TQ says nothing about ``dataset``, or None when it does."""
    summary = dataset.episode_summary()
    if summary["fragment_episodes"]:
        return (f"{summary['fragment_episodes']} of {dataset.num_episodes} episodes end before "
                "termination or the time limit (samples, not trajectories): their mean "
                "return is no policy's return")
    if summary["mean_return"] is None:
        return "no complete episode"
    lo, hi = dataset.ref_min_score, dataset.ref_max_score
    if lo is None or hi is None or hi == lo:
        return "no reference scores (ref_min_score, ref_max_score)"
    return None


def trajectory_quality(dataset: Dataset) -> float | None:
    """TQ: (mean complete-episode return - ref_min) / (ref_max - ref_min); None where
    ``tq_undefined`` gives a reason."""
    if tq_undefined(dataset) is not None:
        return None
    lo, hi = float(dataset.ref_min_score), float(dataset.ref_max_score)
    return (dataset.episode_summary()["mean_return"] - lo) / (hi - lo)


def reference_id(env_id: str | None, entries: dict[str, dict[str, Any]]) -> str | None:
    """The SACo reference among standard ``entries`` for ``env_id``: its dqlrnd dataset,
    else its full-coverage one (the grid world), else None."""
    same = [(d, e) for d, e in sorted(entries.items())
            if env_id and e.get("env_id") == env_id and not e.get("superseded_by")]
    for did, e in same:
        if (e.get("metadata") or {}).get("policy") == REFERENCE_POLICY:
            return did
    for did, e in same:
        if e.get("coverage") == 1.0:
            return did
    return None


def measure(dataset: Dataset, reference: Dataset | None, reference_name: str | None
            ) -> dict[str, Any]:
    """The fields a catalog entry and ``datasets info`` carry: ``tq``, ``saco`` and
    ``measures`` (the counts and definitions behind them)."""
    counting = counting_for(reference if reference is not None else dataset)
    pairs = unique_pairs(dataset, counting)
    ref_pairs = None if reference is None else unique_pairs(reference, counting)
    tq = trajectory_quality(dataset)
    detail = {
        "unique_pairs": pairs,
        "saco_reference": reference_name,
        "reference_unique_pairs": ref_pairs,
        "counting": counting.describe() if reference is not None else None,
        "tq_reference": "0 = ref_min_score (random), 1 = ref_max_score (expert)",
    }
    if tq is None:
        detail["tq_note"] = tq_undefined(dataset)
    if reference is None:
        detail["saco_note"] = "no standard reference dataset for this environment"
    return {"tq": None if tq is None else round(tq, 4),
            "saco": None if not ref_pairs else round(pairs / ref_pairs, 4),
            "measures": detail}


def dataset_fields(dataset: Dataset, entries: dict[str, dict[str, Any]] | None = None
                   ) -> dict[str, Any]:
    """``measure`` of any dataset, against the standard reference of its environment
    (read from this machine's copy; none there: SACo is None and says why)."""
    entries = load_catalog() if entries is None else entries
    ref_id = reference_id(dataset.metadata.get("env_id"), entries)
    if ref_id is None or ref_id == dataset.id:
        return measure(dataset, dataset if ref_id else None, ref_id)
    reference, where = load_local(ref_id, entries[ref_id])
    if reference is not None and reference.obs_shape != dataset.obs_shape:
        reference, where = None, (f"observed otherwise (shape {reference.obs_shape}, this "
                                  f"dataset's {dataset.obs_shape})")
    fields = measure(dataset, reference, ref_id if reference is not None else None)
    if reference is None:
        fields["measures"]["saco_note"] = f"the reference {ref_id} is {where}"
    return fields


def standard_fields(dataset_id: str, entry: dict[str, Any]) -> dict[str, Any]:
    """A standard dataset's measures: the ones its catalog ``entry`` records, else
    computed from this machine's copy (cached per file and sha256, so a second call is
    free); the reference is looked up in the bundled catalog."""
    if all(k in entry for k in FIELDS):
        return {k: entry[k] for k in FIELDS}
    info = entry.get("files", {}).get("data.h5", {})
    fields = _computed(dataset_id, str(info.get("path", "")), str(info.get("sha256", "")))
    return {**fields, "measures": dict(fields["measures"])}


@functools.lru_cache(maxsize=64)
def _computed(dataset_id: str, path: str, sha: str) -> dict[str, Any]:
    dataset, where = load_local(dataset_id, {"files": {"data.h5": {"path": path,
                                                                   "sha256": sha}}})
    if dataset is None:
        return {"tq": None, "saco": None,
                "measures": {"note": f"not measured: the data is {where}"}}
    return dataset_fields(dataset)
