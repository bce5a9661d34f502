"""A run's scores from its evaluations: the one definition of each, for the summary a
run writes and the tables that read its ``evals.jsonl`` (old runs whose summaries lack a
field are scored from their evaluations, the same way).

    final         the last evaluation's mean return (the v1 headline)
    final_last3   the mean of the last :data:`LAST_K` evaluations' mean returns (all of
                  them when a run has fewer): less noisy than one evaluation, as OGBench
                  scores
    best          the best evaluation: optimistic, an oracle's choice of checkpoint made
                  with hindsight on the evaluation episodes; a secondary column only
    final_eval    one evaluation of many episodes after the last update, on starts no
                  curve evaluation used, with its standard error (``final_eval_episodes``)

Normalized scores are the same statistic of the evaluations' ``normalized`` values, None
when any of them is None (no reference scores).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

LAST_K = 3
# The headline score a leaderboard ranks by (a protocol's ``score``): "last" is v1's.
SCORE_RULES = ("last", "last3")
BEST_NOTE = ("optimistic: the best of the curve's evaluations, a checkpoint chosen with "
             "hindsight on the evaluation episodes (an oracle), never the headline")


def last_mean(evals: Sequence[dict[str, Any]], key: str, k: int = LAST_K) -> float | None:
    """Mean of ``key`` over the last ``k`` evaluations (fewer if the run has fewer);
    None when one of them has none."""
    values = [e.get(key) for e in evals[-k:]]
    if not values or any(v is None for v in values):
        return None
    return float(np.mean(np.asarray(values, dtype=np.float64)))


def best_of(evals: Sequence[dict[str, Any]], key: str) -> float | None:
    """The highest ``key`` over the evaluations; None when one of them has none."""
    values = [e.get(key) for e in evals]
    if not values or any(v is None for v in values):
        return None
    return float(max(values))


def rule_score(evals: Sequence[dict[str, Any]], key: str, rule: str) -> float | None:
    """The headline score of ``rule`` (:data:`SCORE_RULES`) of ``key``."""
    if rule == "last3":
        return last_mean(evals, key)
    value = evals[-1].get(key) if evals else None
    return None if value is None else float(value)


def summary_scores(evals: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The last-3 fields a run's summary carries beside ``final_*`` and ``best_*``."""
    return {"final_last3_return": last_mean(evals, "mean_return"),
            "final_last3_normalized": last_mean(evals, "normalized"),
            "final_last3_updates": [e["update"] for e in evals[-LAST_K:]],
            "best_note": BEST_NOTE}


def final_eval_record(update: int, returns: Sequence[float], first_env_seed: int,
                      normalize: Callable[[float], float | None]) -> dict[str, Any]:
    """The final evaluation as a summary records it: its episodes' returns, their mean
    and standard error (sample std / sqrt(n); None for one episode), and both normalized
    (the normalization is affine, so the error scales with it)."""
    x = np.asarray(returns, dtype=np.float64)
    mean = float(np.mean(x))
    stderr = float(np.std(x, ddof=1) / math.sqrt(x.size)) if x.size > 1 else None
    norm = normalize(mean)
    norm_err = None
    if norm is not None and stderr is not None:
        norm_err = abs(float(normalize(mean + stderr)) - float(norm))
    return {"update": update, "episodes": int(x.size), "first_env_seed": first_env_seed,
            "returns": [float(r) for r in x], "mean_return": mean, "stderr": stderr,
            "normalized": None if norm is None else float(norm),
            "normalized_stderr": norm_err}
