"""A dataset page's offline policy evaluation section: from the ``ope`` part of the
dataset's table document (``report.offline``, present only where ``offbench ope`` results
sit beside the runs), an estimate-vs-online scatter per estimator, the DOPE metrics
(Spearman's rho, regret@1, abs error) and each algorithm's offline-selected seed beside
the oracle's. Without OPE results the section is empty: the page is as before."""

from __future__ import annotations

from typing import Any

from offbench.agents.registry import display_label
from offbench.report.offline import fmt
from offbench.report.palette import algo_color
from offbench.report.site.html import cell, esc, figure, layout_of, rounded, table


def _scatter(did: str, name: str, points: list[dict[str, Any]], unit: str) -> dict[str, Any]:
    """One estimator's runs: x = its estimate, y = the online final score, one trace per
    algorithm; a value estimate on the score's scale gets the y = x line."""
    data = []
    for algo in dict.fromkeys(p["algo"] for p in points):
        mine = [p for p in points if p["algo"] == algo and p["online"] is not None]
        label = esc(display_label(algo))
        data.append({"type": "scatter", "mode": "markers", "name": label,
                     "x": rounded([p["estimate"] for p in mine]),
                     "y": rounded([p["online"] for p in mine]),
                     "text": [f"{label} seed {int(p['seed'])}" for p in mine],
                     "marker": {"color": algo_color(algo), "size": 9},
                     "hovertemplate": f"%{{text}}<br>{esc(name)}: %{{x:.3f}}<br>online: "
                                      "%{y:.1f}<extra></extra>"})
    normalized = bool(points) and all(p["scale"] == "normalized" for p in points)
    if normalized:
        xs = [v for p in points for v in (p["estimate"], p["online"]) if v is not None]
        lo, hi = min(xs), max(xs)
        data.append({"type": "scatter", "mode": "lines", "name": "estimate = online",
                     "x": rounded([lo, hi]), "y": rounded([lo, hi]), "hoverinfo": "skip",
                     "line": {"color": "#999999", "dash": "dot", "width": 1}})
    x_title = f"{name} estimate ({'normalized points' if normalized else 'selection score'})"
    layout = layout_of(f"{esc(did)}: {esc(name)} against the online score", x_title,
                       f"online final {unit}")
    return {"data": data, "layout": layout}


def _metric_rows(metrics: dict[str, Any]) -> list[str]:
    return [f'<tr data-estimator="{esc(n)}">' + "".join([
        cell(esc(n), n), cell(esc(m.get("policies")), m.get("policies")),
        cell(esc(fmt(m.get("spearman"), 2)), m.get("spearman")),
        cell(esc(fmt(m.get("regret_at_1"))), m.get("regret_at_1")),
        cell(esc(fmt(m.get("abs_error"))), m.get("abs_error"))]) + "</tr>"
        for n, m in metrics.items() if isinstance(m, dict)]


def _selected_rows(doc: dict[str, Any]) -> list[str]:
    rows = []
    for row in doc["rows"]:
        sel = row.get("offline_selected")
        if not sel:
            continue
        rows.append(f'<tr data-algo="{esc(row["algo"])}">' + "".join([
            cell(esc(row["algo"]), row["algo"]),
            cell(esc(f"{fmt(sel['score'])} (seed {sel['seed']})"), sel["score"]),
            cell(esc(f"{fmt(sel['oracle'])} (seed {sel['oracle_seed']})"), sel["oracle"]),
            cell(esc(fmt(sel["regret"])), sel["regret"]),
            cell(esc(f"{sel['seeds_scored']}/{row['n_seeds']}"), sel["seeds_scored"])])
            + "</tr>")
    return rows


def render(doc: dict[str, Any]) -> str:
    """The section, or "" without OPE results; results this code cannot lay out are said
    in one line rather than stopping the whole site."""
    ope = doc.get("ope")
    if not ope:
        return ""
    did = doc["dataset"]["dataset_id"]
    unit = "normalized score" if doc["score"] == "normalized" else "return"
    try:
        selector = esc(ope["selector"])
        parts = ['<h2 id="ope">Offline policy evaluation</h2>\n<p>From <code>'
                 f'{esc(ope["source"])}</code>, written by <code>offbench ope</code>: each '
                 "estimator's value of every run, from the data alone, against the run's "
                 "online final score. Spearman's rho: rank agreement over the dataset's runs; "
                 "regret@1: the online score lost by choosing the run the estimator ranks "
                 "first instead of the best one.</p>\n",
                 table("ope-metrics", [("estimator", "text"), ("policies", "num"),
                                       ("Spearman rho", "num"), ("regret@1", "num"),
                                       ("abs error", "num")], _metric_rows(ope["metrics"]),
                       sortable=False),
                 f"<h3>Offline-selected seed against the oracle ({selector})</h3>\n",
                 table("ope-selected", [("algorithm", "text"), ("offline-selected", "num"),
                                        ("oracle (best seed)", "num"), ("regret", "num"),
                                        ("seeds scored", "num")], _selected_rows(doc),
                       sortable=False)]
        for name, points in ope["points"].items():
            parts.append(figure(f"ope-{name}", _scatter(did, name, points, unit)))
    except (KeyError, TypeError, ValueError, AttributeError):
        return ('<h2 id="ope">Offline policy evaluation</h2>\n<p class="note">The OPE results '
                "are not a document this version can show; rerun <code>offbench ope</code>."
                "</p>\n")
    return "".join(parts)
