"""Learning-curve figures (the paper's Figures 9-11), drawn headless with matplotlib's Agg.

Per algorithm: each seed's evaluation returns are smoothed by a centred moving average
over evaluations whose window shrinks at both ends (``stats.centred_moving_average``), then
averaged over seeds; the shaded band is a 95% bootstrap CI of that mean over seeds at every
evaluation point. The shrinking ends make the line start and end at the evaluations
themselves, so its last point is the mean final score the table reports (a trailing window
would end at the average of the last few evaluations: over 3 evaluations of a rising
curve, about half the final score). The raw mean over seeds is drawn as dots under the
line, and the figure's title says both. Seeds are aligned on the updates all of them
evaluated at.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from offbench.agents.registry import display_label, display_order  # noqa: E402
from offbench.report import stats  # noqa: E402
from offbench.report.palette import algo_color  # noqa: E402
from offbench.report.runs_index import Run, RunIndex  # noqa: E402

# PNG metadata Matplotlib would stamp (its version) is dropped, so rebuilds are byte-identical.
PNG_METADATA = {"Software": None}


def seed_curves(runs: list[Run], key: str, window: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(updates, smoothed values (seeds, points), raw values (seeds, points)) on the
    updates every seed evaluated at."""
    common = sorted(set.intersection(*({e["update"] for e in r.evals} for r in runs)))
    raw = []
    for r in runs:
        by_update = {e["update"]: e.get(key) for e in r.evals}
        raw.append([by_update[u] for u in common])
    raw_arr = np.asarray(raw, dtype=np.float64).reshape(len(runs), len(common))
    smooth = np.asarray([stats.centred_moving_average(row, window) for row in raw_arr],
                        dtype=np.float64).reshape(raw_arr.shape)
    return np.asarray(common, dtype=np.int64), smooth, raw_arr


def mean_band(values: np.ndarray, reps: int, seed: int) -> tuple[np.ndarray, ...]:
    """Mean over seeds and a 95% percentile-bootstrap band of it, per point."""
    n = values.shape[0]
    rng = np.random.default_rng(seed)
    boot = values[rng.integers(0, n, size=(reps, n))].mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5], axis=0)
    return values.mean(axis=0), lo, hi


def plot_dataset(index: RunIndex, dataset_id: str, window: int = 5, reps: int = 1000,
                 seed: int = 0) -> bytes:
    """PNG bytes of one dataset's learning curves: return (and normalized score) vs updates."""
    algos = display_order(index.algos(dataset_id))  # the specs' order
    runs = {a: index.select(dataset_id, a) for a in algos}
    with_norm = bool(algos) and all(
        e.get("normalized") is not None for rs in runs.values() for r in rs for e in r.evals)
    panels = [("mean_return", "evaluation return")]
    if with_norm:
        panels.append(("normalized", "normalized score"))
    fig, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 4.2), dpi=100,
                             squeeze=False)
    for ax, (key, label) in zip(axes[0], panels, strict=True):
        for algo in algos:
            rs = runs[algo]
            updates, values, raw = seed_curves(rs, key, window)
            if updates.size == 0:
                continue
            mid, lo, hi = mean_band(values, reps, seed)
            color = algo_color(algo)  # the site's colour too
            ax.scatter(updates, raw.mean(axis=0), color=color, s=10, alpha=0.55, lw=0)
            ax.plot(updates, mid, color=color, lw=1.8, label=f"{display_label(algo)} (n={len(rs)})")
            ax.fill_between(updates, lo, hi, color=color, alpha=0.2, lw=0)
        ax.set_xlabel("gradient updates")
        ax.set_ylabel(f"{label} (centred moving avg, {window} evals)")
        ax.grid(alpha=0.3)
        if algos:
            ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"{dataset_id}: mean over seeds, shaded 95% bootstrap CI\n"
                 f"line: centred moving average over {window} evaluations, the window "
                 "shrinking at both ends\n(the last point is the final evaluation); "
                 "dots: raw mean over seeds", fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


def figure_png(fig) -> bytes:
    """Render and close a figure; PNG bytes with no version metadata."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata=PNG_METADATA)
    plt.close(fig)
    return buf.getvalue()
