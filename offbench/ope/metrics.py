"""DOPE-style metrics of an estimator over a set of policies (Fu et al. 2021, "Benchmarks
for Deep Off-Policy Evaluation", section 5), against the policies' online scores:

- absolute error: mean |estimate - online| in normalized points (value estimators only);
- Spearman's rho between estimates and online scores (ties get their mean rank);
- regret@1: the best online score minus the online score of the policy the estimator
  ranks first, in normalized points: what choosing offline costs against an oracle.

A score where lower is better (TD error) is negated before ranking.
"""

from __future__ import annotations

from typing import Any

import numpy as np

MIN_POLICIES = 3  # fewer: a rank correlation says nothing


def ranks(x: np.ndarray) -> np.ndarray:
    """1-based ranks, ties given the mean of the ranks they span."""
    x = np.asarray(x, dtype=np.float64)
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(1, len(x) + 1)
    for v in np.unique(x):
        tie = x == v
        r[tie] = r[tie].mean()
    return r


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman's rho (Pearson's r of the ranks); None when either side is constant."""
    rx, ry = ranks(x), ranks(y)
    if len(rx) < 2 or rx.std() == 0 or ry.std() == 0:
        return None
    return float(np.corrcoef(rx, ry)[0, 1])


def regret_at_1(scores: np.ndarray, online: np.ndarray) -> float:
    """Best online score minus that of the top-scored policy (the first on ties)."""
    online = np.asarray(online, dtype=np.float64)
    return float(online.max() - online[int(np.argmax(scores))])


def dope_metrics(estimates, online, higher_is_better: bool = True, value: bool = True
                 ) -> dict[str, Any] | None:
    """The three metrics of one estimator over paired (estimate, online) lists; None with
    fewer than :data:`MIN_POLICIES` pairs. ``value``: the estimates are on the online
    scores' scale, so an absolute error means something."""
    est, on = np.asarray(estimates, dtype=np.float64), np.asarray(online, dtype=np.float64)
    if len(est) < MIN_POLICIES:
        return None
    scores = est if higher_is_better else -est
    return {"policies": int(len(est)),
            "abs_error": float(np.abs(est - on).mean()) if value else None,
            "spearman": spearman(scores, on), "regret_at_1": regret_at_1(scores, on)}
