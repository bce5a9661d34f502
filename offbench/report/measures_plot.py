"""Each algorithm's score against the dataset measures TQ and SACo (Schweighofer et al.
2022, ``offbench.data.measures``): one panel per algorithm in the (SACo, TQ) plane, a
dataset's marker coloured by the algorithm's final normalized score on it (the IQM over
seeds of the leaderboard's JSON). It shows which method fits which data: the paper found
the DQN family needing high SACo and behaviour cloning competitive when TQ is high.

Datasets without a TQ (the grid world's one-step samples) sit on a row of their own
below the axis, marked "n/a". A PNG (matplotlib's Agg, no version metadata, so rebuilds
are byte-identical) and a plotly figure (plain JSON) draw the same points.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

from offbench.data import measures  # noqa: E402

PNG_METADATA = {"Software": None}
NA_TQ = -0.25  # where a dataset without TQ is drawn
SCORE_RANGE = (0.0, 100.0)  # the colour scale; scores outside take the end colours
COLORMAP = "viridis"
SACO_MAX = 1.2  # the x range: every standard dataset's SACo is in [0.1, 1.15]


@dataclass(frozen=True)
class Point:
    """One algorithm on one dataset."""

    dataset_id: str
    algo: str
    tq: float | None
    saco: float
    score: float  # IQM over seeds of the final normalized score


def points(docs: list[dict[str, Any]], entries: dict[str, dict[str, Any]]) -> list[Point]:
    """Every (dataset, algorithm) of the leaderboard ``docs`` whose dataset is standard
    and has a SACo; measures from the catalog ``entries`` (or measured here)."""
    out = []
    for doc in sorted(docs, key=lambda d: d["dataset"]["dataset_id"]):
        did = doc["dataset"]["dataset_id"]
        if did not in entries:
            continue
        fields = measures.standard_fields(did, entries[did])
        if fields["saco"] is None:
            continue
        for row in sorted(doc["rows"], key=lambda r: r["algo"]):
            out.append(Point(did, row["algo"], fields["tq"], fields["saco"],
                             float(row["final"]["iqm"])))
    return out


def _y(p: Point) -> float:
    return NA_TQ if p.tq is None else p.tq


def draw_png(pts: list[Point]) -> bytes:
    """The panels as PNG bytes."""
    algos = sorted({p.algo for p in pts})
    fig, axes = plt.subplots(1, len(algos), figsize=(3.2 * len(algos), 3.6), sharex=True,
                             sharey=True, squeeze=False, constrained_layout=True)
    for ax, algo in zip(axes[0], algos, strict=True):
        mine = [p for p in pts if p.algo == algo]
        dots = ax.scatter([p.saco for p in mine], [_y(p) for p in mine],
                          c=[p.score for p in mine], cmap=COLORMAP, vmin=SCORE_RANGE[0],
                          vmax=SCORE_RANGE[1], s=42, edgecolors="black", linewidths=0.4)
        ax.set_title(algo)
        ax.set_xlim(0.0, SACO_MAX)
        ax.set_xlabel("SACo (vs. the reference dataset)")
        ax.axhline(NA_TQ / 2, color="#c8c8c8", linewidth=0.8)
        ax.grid(True, color="#e5e5e5", linewidth=0.6)
    axes[0][0].set_ylabel("TQ")
    axes[0][0].set_yticks([NA_TQ, 0.0, 0.25, 0.5, 0.75, 1.0],
                          ["n/a", "0", "0.25", "0.5", "0.75", "1"])
    bar = fig.colorbar(dots, ax=axes[0].tolist(), shrink=0.9)
    bar.set_label("final normalized score (IQM over seeds)")
    fig.suptitle("Score by dataset trajectory quality (TQ) and state-action coverage (SACo)",
                 fontsize=11)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata=PNG_METADATA)
    plt.close(fig)
    return buf.getvalue()


def plotly_figure(pts: list[Point]) -> dict[str, Any]:
    """The same panels as a plotly.js figure (plain JSON), a dataset's id on hover."""
    algos = sorted({p.algo for p in pts})
    width = 1.0 / len(algos)
    traces, layout = [], {"hovermode": "closest", "height": 420, "margin": {"t": 70},
                          "paper_bgcolor": "#ffffff", "plot_bgcolor": "#ffffff",
                          "title": {"text": "Final normalized score (colour) by TQ and SACo",
                                    "font": {"size": 14}}, "annotations": []}
    for i, algo in enumerate(algos):
        mine = [p for p in pts if p.algo == algo]
        axis = "" if i == 0 else str(i + 1)
        traces.append({
            "type": "scatter", "mode": "markers", "name": algo, "showlegend": False,
            "xaxis": f"x{axis}", "yaxis": f"y{axis}",
            "x": [p.saco for p in mine], "y": [_y(p) for p in mine],
            "text": [p.dataset_id for p in mine],
            "customdata": [[round(p.score, 2), "n/a" if p.tq is None else round(p.tq, 3)]
                           for p in mine],
            "hovertemplate": (f"{algo} on %{{text}}<br>score %{{customdata[0]}}<br>"
                              "TQ %{customdata[1]}, SACo %{x:.3f}<extra></extra>"),
            "marker": {"color": [round(p.score, 2) for p in mine], "colorscale": "Viridis",
                       "cmin": SCORE_RANGE[0], "cmax": SCORE_RANGE[1], "size": 10,
                       "line": {"color": "#000000", "width": 0.5},
                       "showscale": i == len(algos) - 1,
                       "colorbar": {"title": {"text": "score"}}},
        })
        lo, hi = i * width + 0.02, (i + 1) * width - 0.02
        layout[f"xaxis{axis}"] = {"range": [0, SACO_MAX], "domain": [lo, hi],
                                  "gridcolor": "#e5e5e5",
                                  "title": {"text": "SACo"}}
        layout[f"yaxis{axis}"] = {"range": [NA_TQ - 0.1, 1.1], "gridcolor": "#e5e5e5",
                                  "anchor": f"x{axis}", "tickvals": [NA_TQ, 0, 0.5, 1],
                                  "ticktext": ["n/a", "0", "0.5", "1"],
                                  "title": {"text": "TQ" if i == 0 else ""}}
        layout["annotations"].append({"text": algo, "showarrow": False, "xref": "paper",
                                      "yref": "paper", "x": (lo + hi) / 2, "y": 1.06})
    return {"data": traces, "layout": layout}
