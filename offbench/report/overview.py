"""The numbers of the site's front page, from the per-dataset JSON documents alone: the
datasets x algorithms matrix, rliable-style performance profiles and the probability of
improvement over a reference algorithm. Pages only lay these out; nothing is computed in
a browser, so the page shows what the tables hold.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from offbench.agents.registry import display_order
from offbench.report import stats
from offbench.report.leaderboard import LEVELS, _fmt, _r, quality

# The method the benchmark was built to study: the improvement chart compares it with each
# other algorithm (the first algorithm of a board without it).
REFERENCE = "diql"
PROFILE_POINTS = 101


def board_algos(docs: list[dict[str, Any]]) -> list[str]:
    """Every algorithm with a row, in the registry's fixed order (built-ins first)."""
    return display_order([row["algo"] for d in docs for row in d["rows"]])


def env_group(dataset_id: str) -> str:
    """The environment a dataset belongs to: its id before the last '/' (offbench/cartpole)."""
    return dataset_id.rsplit("/", 1)[0] if "/" in dataset_id else dataset_id


def _level_key(dataset_id: str) -> tuple[int, str, str]:
    level = quality(dataset_id)
    return (LEVELS.index(level) if level in LEVELS else len(LEVELS), level, dataset_id)


def best_of(cells: dict[str, dict[str, Any]]) -> list[str]:
    """The algorithms whose IQM, as printed, equals the row's highest (ties all marked)."""
    values = {a: c["iqm"] for a, c in cells.items() if c["iqm"] is not None}
    if not values:
        return []
    top = _fmt(max(values.values()))
    return [a for a, v in values.items() if _fmt(v) == top]


def matrix(docs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Groups ({"env", "rows"}) of rows ({"dataset", "level", "score", "cells", "best"}),
    environments sorted, levels in :data:`LEVELS` order; a cell per algorithm that ran."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for doc in sorted(docs, key=lambda d: _level_key(d["dataset"]["dataset_id"])):
        did = doc["dataset"]["dataset_id"]
        if not doc["rows"]:
            continue
        cells = {row["algo"]: {"iqm": row["final"]["iqm"], "iqm_ci": row["final"]["iqm_ci"],
                               "n_seeds": row["n_seeds"]} for row in doc["rows"]}
        groups.setdefault(env_group(did), []).append(
            {"dataset": did, "level": quality(did), "score": doc["score"], "cells": cells,
             "best": best_of(cells)})
    return [{"env": env, "rows": groups[env]} for env in sorted(groups)]


def normalized_scores(docs: list[dict[str, Any]]) -> dict[str, dict[str, list[float]]]:
    """Per algorithm, per dataset with reference scores: every seed's final normalized
    score (what the aggregate IQM pools)."""
    out: dict[str, dict[str, list[float]]] = {}
    for doc in docs:
        if doc["score"] != "normalized":
            continue
        for row in doc["rows"]:
            out.setdefault(row["algo"], {})[doc["dataset"]["dataset_id"]] = list(
                row["final"]["per_seed"])
    return {a: out[a] for a in display_order(list(out))}


def _taus(scores: dict[str, dict[str, list[float]]]) -> np.ndarray:
    pooled = [v for per in scores.values() for s in per.values() for v in s]
    lo, hi = float(np.floor(min(pooled))), float(np.ceil(max(pooled)))
    if hi <= lo:
        lo, hi = lo - 1.0, hi + 1.0
    return np.linspace(lo, hi, PROFILE_POINTS)


def profiles(docs: list[dict[str, Any]], reps: int, seed: int) -> dict[str, Any]:
    """The fraction of each algorithm's runs with a normalized score above tau, at
    :data:`PROFILE_POINTS` taus from the lowest score to the highest, with a 95% band
    (seeds resampled within each dataset). Empty when no dataset has reference scores."""
    scores = normalized_scores(docs)
    if not scores:
        return {}
    taus = _taus(scores)
    algos = {}
    for algo, per in scores.items():
        strata = list(per.values())
        lo, hi = stats.profile_band(strata, taus, reps=reps, seed=seed)
        algos[algo] = {"fraction": [_r(v) for v in stats.performance_profile(
                           [v for s in strata for v in s], taus)],
                       "lo": [_r(v) for v in lo], "hi": [_r(v) for v in hi],
                       "datasets": len(strata), "runs": sum(len(s) for s in strata)}
    return {"taus": [_r(t) for t in taus], "algos": algos}


def reference_algo(algos: list[str]) -> str | None:
    if REFERENCE in algos:
        return REFERENCE
    return algos[0] if algos else None


def improvement(docs: list[dict[str, Any]], reps: int, seed: int) -> dict[str, Any]:
    """P(reference > X) for each other algorithm X: the mean over the datasets (with
    reference scores) both ran of the per-dataset P, with its stratified bootstrap CI."""
    scores = normalized_scores(docs)
    ref = reference_algo(list(scores))
    if ref is None or len(scores) < 2:
        return {}
    rows = []
    for other, per in scores.items():
        shared = sorted(set(per) & set(scores[ref]))
        if other == ref or not shared:
            continue
        pairs = [(scores[ref][d], per[d]) for d in shared]
        lo, hi = stats.improvement_ci(pairs, reps=reps, seed=seed)
        rows.append({"algo": other, "p": _r(stats.average_probability_of_improvement(pairs)),
                     "ci": [_r(lo), _r(hi)], "datasets": len(shared),
                     "runs": sum(len(b) for _, b in pairs),
                     "ref_runs": sum(len(a) for a, _ in pairs)})
    return {"reference": ref, "rows": rows}
