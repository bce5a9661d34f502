"""Statistics for leaderboards: IQM, stratified bootstrap CIs, probability of improvement.

numpy only (no scipy, no rliable). The definitions follow Agarwal et al., "Deep RL at the
Edge of the Statistical Precipice" (NeurIPS 2021), and are written out here because the
committed tables must be reproducible to the byte:

- IQM is the mean of the empirical quantile function over [0.25, 0.75]. Each of the n
  sorted scores owns probability mass 1/n; a score whose mass straddles a quartile counts
  with the fraction inside. For n divisible by 4 this is the 25%-trimmed mean; for n = 5
  it is 0.3 x(2) + 0.4 x(3) + 0.3 x(4).
- Confidence intervals are percentile bootstrap intervals. "Stratified" means the seeds of
  each task (dataset) are resampled with replacement within that task, so every bootstrap
  sample keeps the same number of runs per task. The RNG is seeded: the same scores give
  the same interval every time.
- Probability of improvement P(A > B) = U / (n_A n_B), U the Mann-Whitney statistic with
  ties counted 1/2; across tasks, the mean of the per-task probabilities (every task
  weighs the same, however many seeds it has).
- A pairwise claim over tasks (:func:`stratified_difference_ci`) resamples each side's
  seeds within each task, the two sides independently, and takes the percentile
  interval of the statistic's difference.
- A performance profile is the run-score distribution: at each threshold tau, the
  fraction of runs (seeds pooled over tasks) whose score is strictly above tau.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from offbench.errors import InvalidInputError

DEFAULT_REPS = 2000
DEFAULT_SEED = 0
# Resamples beyond this change a 95% CI by less than its last printed digit, and cost
# reps x seeds floats of memory: 10^9 was a MemoryError, not a better interval.
MIN_REPS, MAX_REPS = 100, 100_000


def check_reps(reps: int) -> None:
    """Refuse a bootstrap size outside [MIN_REPS, MAX_REPS] with one line."""
    if isinstance(reps, bool) or not isinstance(reps, int) or not MIN_REPS <= reps <= MAX_REPS:
        raise InvalidInputError(
            f"--reps must be from {MIN_REPS} to {MAX_REPS} bootstrap resamples, got {reps}")


def _iqm_weights(n: int) -> np.ndarray:
    """Weight of each sorted position in the IQM of n scores (sums to 1)."""
    edges = np.arange(n + 1) / n
    inside = np.clip(np.minimum(edges[1:], 0.75) - np.maximum(edges[:-1], 0.25), 0.0, None)
    return inside / 0.5


def iqm(scores, axis: int | None = None) -> float | np.ndarray:
    """Interquartile mean: mean of the quantile function on [0.25, 0.75] (see module doc).

    ``axis=None`` pools every score (rliable's aggregate IQM of a runs x tasks matrix);
    an integer axis computes one IQM per slice along it.
    """
    x = np.asarray(scores, dtype=np.float64)
    if axis is None:
        x = x.ravel()
        axis = 0
    x = np.moveaxis(x, axis, -1)
    n = x.shape[-1]
    if n == 0:
        raise ValueError("IQM of an empty set of scores")
    out = np.sort(x, axis=-1) @ _iqm_weights(n)
    return float(out) if np.ndim(out) == 0 else out


def mean(scores, axis: int | None = None) -> float | np.ndarray:
    """Arithmetic mean (pooled when ``axis=None``), for use as a bootstrap statistic."""
    out = np.mean(np.asarray(scores, dtype=np.float64), axis=axis)
    return float(out) if np.ndim(out) == 0 else out


def _strata(scores) -> list[np.ndarray]:
    """A runs x tasks matrix, one task's scores, or a list of per-task score vectors."""
    if isinstance(scores, np.ndarray):
        x = scores.astype(np.float64)
        return [x[:, j] for j in range(x.shape[1])] if x.ndim == 2 else [x.ravel()]
    items = list(scores)
    if items and np.ndim(items[0]) == 0:
        return [np.asarray(items, dtype=np.float64)]
    return [np.asarray(s, dtype=np.float64).ravel() for s in items]


def bootstrap_distribution(
    scores,
    statistic: Callable = iqm,
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
) -> np.ndarray:
    """``reps`` values of ``statistic`` on stratified resamples (seeds within each task).

    ``scores`` is a runs x tasks matrix, one task's 1-D scores, or a list of per-task
    score vectors of any lengths. ``statistic`` takes a (reps, n) array and ``axis=1``.
    """
    strata = _strata(scores)
    if not strata or any(s.size == 0 for s in strata):
        raise ValueError("bootstrap needs at least one score in every stratum")
    rng = np.random.default_rng(seed)
    samples = [s[rng.integers(0, s.size, size=(reps, s.size))] for s in strata]
    return np.asarray(statistic(np.concatenate(samples, axis=1), axis=1), dtype=np.float64)


def percentile_ci(values: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """Central ``level`` percentile interval of bootstrap values (numpy's linear rule)."""
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(values, [tail, 100.0 - tail])
    return float(lo), float(hi)


def stratified_bootstrap_ci(
    scores,
    statistic: Callable = iqm,
    reps: int = DEFAULT_REPS,
    level: float = 0.95,
    seed: int = DEFAULT_SEED,
) -> tuple[float, float]:
    """95% (by default) stratified percentile-bootstrap CI of ``statistic`` of ``scores``."""
    return percentile_ci(bootstrap_distribution(scores, statistic, reps, seed), level)


def probability_of_improvement(a: Sequence[float], b: Sequence[float]) -> float:
    """P(X > Y) for X drawn from ``a``, Y from ``b``: Mann-Whitney U / (n_a n_b), ties 1/2."""
    x = np.asarray(a, dtype=np.float64)[:, None]
    y = np.asarray(b, dtype=np.float64)[None, :]
    if x.size == 0 or y.size == 0:
        raise ValueError("probability of improvement needs scores on both sides")
    return float(((x > y).sum() + 0.5 * (x == y).sum()) / (x.size * y.size))


def performance_profile(scores, taus: Sequence[float]) -> np.ndarray:
    """Fraction of ``scores`` (pooled) strictly above each of ``taus``."""
    x = np.asarray(scores, dtype=np.float64).ravel()
    if x.size == 0:
        raise ValueError("a performance profile needs at least one score")
    t = np.asarray(taus, dtype=np.float64)
    return (x[None, :] > t[:, None]).mean(axis=1)


def profile_band(scores, taus: Sequence[float], reps: int = DEFAULT_REPS,
                 level: float = 0.95, seed: int = DEFAULT_SEED) -> tuple[np.ndarray, np.ndarray]:
    """Pointwise percentile-bootstrap band of the profile, seeds resampled within each task
    (``scores`` as :func:`bootstrap_distribution` takes them)."""
    t = np.asarray(taus, dtype=np.float64)

    def fractions(x: np.ndarray, axis: int) -> np.ndarray:  # (reps, n) -> (reps, taus)
        return (np.moveaxis(x, axis, -1)[..., None] > t).mean(axis=-2)

    boot = bootstrap_distribution(scores, fractions, reps, seed)
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(boot, [tail, 100.0 - tail], axis=0)
    return lo, hi


def average_probability_of_improvement(pairs: Sequence[tuple[Sequence[float], Sequence[float]]]
                                       ) -> float:
    """Mean over tasks of P(X > Y), one (scores of X, scores of Y) pair per task."""
    if not pairs:
        raise ValueError("probability of improvement needs at least one task")
    return float(np.mean([probability_of_improvement(a, b) for a, b in pairs]))


def _resampled_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) of each resample: x is (reps, n_x), y (reps, n_y); in slices of resamples
    so that many seeds never need a reps x n_x x n_y array at once."""
    step = max(1, 4_000_000 // max(1, x.shape[1] * y.shape[1]))
    out = np.empty(x.shape[0], dtype=np.float64)
    for i in range(0, x.shape[0], step):
        a, b = x[i:i + step, :, None], y[i:i + step, None, :]
        out[i:i + step] = ((a > b).mean(axis=(1, 2)) + 0.5 * (a == b).mean(axis=(1, 2)))
    return out


def improvement_ci(pairs: Sequence[tuple[Sequence[float], Sequence[float]]],
                   reps: int = DEFAULT_REPS, level: float = 0.95, seed: int = DEFAULT_SEED
                   ) -> tuple[float, float]:
    """Bootstrap CI of :func:`average_probability_of_improvement`: each task's seeds of
    each side resampled independently (stratified by task, as rliable does)."""
    if not pairs:
        raise ValueError("probability of improvement needs at least one task")
    rng = np.random.default_rng(seed)
    total = np.zeros(reps, dtype=np.float64)
    for a, b in pairs:
        x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        if x.size == 0 or y.size == 0:
            raise ValueError("probability of improvement needs scores on both sides")
        total += _resampled_improvement(x[rng.integers(0, x.size, size=(reps, x.size))],
                                        y[rng.integers(0, y.size, size=(reps, y.size))])
    return percentile_ci(total / len(pairs), level)


def stratified_difference_ci(
    a,
    b,
    statistic: Callable = iqm,
    reps: int = DEFAULT_REPS,
    level: float = 0.95,
    seed: int = DEFAULT_SEED,
) -> tuple[float, float]:
    """CI of ``statistic(A) - statistic(B)`` over several tasks: each algorithm's seeds
    resampled with replacement within each task, the two independently (rliable's
    stratified bootstrap, for a pairwise claim such as "IQL leads CQL on the dqlrnd
    datasets"). ``a`` and ``b`` as :func:`bootstrap_distribution` takes them, their
    tasks in the same order; a task may hold other seed counts on each side."""
    strata_a, strata_b = _strata(a), _strata(b)
    if len(strata_a) != len(strata_b):
        raise ValueError("a pairwise difference needs the same tasks on both sides")
    if not strata_a or any(s.size == 0 for s in strata_a + strata_b):
        raise ValueError("bootstrap needs at least one score in every stratum")
    rng = np.random.default_rng(seed)

    def resample(strata: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([s[rng.integers(0, s.size, size=(reps, s.size))]
                               for s in strata], axis=1)

    diffs = statistic(resample(strata_a), axis=1) - statistic(resample(strata_b), axis=1)
    return percentile_ci(np.asarray(diffs, dtype=np.float64), level)


def difference_ci(
    a: Sequence[float],
    b: Sequence[float],
    reps: int = DEFAULT_REPS,
    level: float = 0.95,
    seed: int = DEFAULT_SEED,
) -> tuple[float, float]:
    """Bootstrap CI of mean(a) - mean(b), resampling each side's seeds independently."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.size == 0 or y.size == 0:
        raise ValueError("a difference CI needs scores on both sides")
    rng = np.random.default_rng(seed)
    dx = x[rng.integers(0, x.size, size=(reps, x.size))].mean(axis=1)
    dy = y[rng.integers(0, y.size, size=(reps, y.size))].mean(axis=1)
    return percentile_ci(dx - dy, level)


def moving_average(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing moving average: y[i] = mean(x[max(0, i - window + 1) : i + 1]).

    The window shrinks at the start (the first point is x[0] itself), so the curve
    has as many points as evaluations and never looks into the future.
    """
    if window < 1:
        raise ValueError(f"moving-average window must be >= 1, got {window}")
    x = np.asarray(values, dtype=np.float64)
    csum = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(x.size)
    start = np.maximum(0, idx - window + 1)
    return (csum[idx + 1] - csum[start]) / (idx + 1 - start)


def centred_moving_average(values: Sequence[float], window: int) -> np.ndarray:
    """Centred moving average whose window shrinks at both ends to stay centred:
    y[i] = mean(x[i - k : i + k + 1]) with k = min(window // 2, i, n - 1 - i).

    So y[0] = x[0] and y[-1] = x[-1]: a curve ends exactly at the last evaluation (the
    final score a table reports), however few evaluations there are, instead of lagging
    behind it as a trailing average does.
    """
    if window < 1:
        raise ValueError(f"moving-average window must be >= 1, got {window}")
    x = np.asarray(values, dtype=np.float64)
    csum = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(x.size)
    k = np.minimum(window // 2, np.minimum(idx, x.size - 1 - idx))
    return (csum[idx + k + 1] - csum[idx - k]) / (2 * k + 1)


def mean_std(values: Sequence[float]) -> tuple[float, float | None]:
    """Mean and sample standard deviation (ddof=1; None for a single seed)."""
    x = np.asarray(values, dtype=np.float64)
    return float(x.mean()), (float(x.std(ddof=1)) if x.size > 1 else None)
