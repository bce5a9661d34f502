"""One dataset's leaderboard page: the Markdown table's columns, interactive learning
curves, the P(A beats B) matrix of ``offbench compare`` and links to every run's config.

Every number comes from the functions that make the Markdown and PNG files: the table
from the dataset's JSON document (``leaderboard.dataset_doc``), the curves from
``curves.seed_curves`` and ``curves.mean_band`` (the PNG's smoothing, band and
bootstrap seed), the matrix from ``compare``'s pairwise statistics.
"""

from __future__ import annotations

import json
from typing import Any

from offbench.agents.registry import display_label, display_order
from offbench.report.compare import _pairs
from offbench.report.curves import mean_band, seed_curves
from offbench.report.leaderboard import _fmt, _listing, grid_lines, rule_words
from offbench.report.offline import split_lines
from offbench.report.palette import algo_color
from offbench.report.runs_index import Run, RunIndex, dataset_folder
from offbench.report.site import ope_section, qerror_section
from offbench.report.site.html import cell, dl, esc, figure, layout_of, rounded, table
from offbench.runs import CONFIG

# (evaluation key, axis label, figure id)
CURVE_PANELS = (("mean_return", "evaluation return", "curve-return"),
                ("normalized", "normalized score", "curve-normalized"))


def page_name(dataset_id: str) -> str:
    return f"datasets/{dataset_folder(dataset_id)}.html"


def _anchor(run: Run) -> str:
    """The id of a run's config on its dataset's page: its folder's name."""
    return f"{run.path.parent.name}-{run.path.name}"


def _config_links(index: RunIndex | None, doc: dict[str, Any], row: dict[str, Any]) -> str:
    """Links to the row's runs' configs further down the page."""
    runs = index.select(doc["dataset"]["dataset_id"], row["algo"]) if index else []
    if not runs:  # the runs are not in the scanned folder: the Markdown's path, as text
        return esc(f"{row['configs']}/")
    return " ".join(f'<a href="#{esc(_anchor(r))}">seed {r.seed}</a>' for r in runs)


def configs_section(index: RunIndex, did: str, algos: list[str]) -> str:
    """Each included run's config as parsed, printed again (never the file's bytes:
    nothing but the run's own data is published), folded one per run."""
    parts = [f'<h2 id="configs">Run configs</h2>\n<p>Each run\'s <code>{CONFIG}</code> '
             "(agent config, run protocol, dataset id and sha256, versions), for the runs "
             "in the table.</p>\n"]
    for algo in algos:
        for r in index.select(did, algo):
            text = json.dumps(r.config, indent=2, sort_keys=True, ensure_ascii=False)
            parts.append(f'<details id="{esc(_anchor(r))}"><summary>{esc(algo)} seed '
                         f"{r.seed} <code>{esc(index.relpath(r.path))}</code></summary>\n"
                         f"<pre>{esc(text)}</pre></details>\n")
    return "".join(parts)


def table_rows(doc: dict[str, Any], index: RunIndex | None) -> list[str]:
    """The rows of the Markdown table, cell for cell, with sort keys."""
    grid = doc["dataset"].get("grid")
    rows = []
    for row in doc["rows"]:
        f, raw, best = row["final"], row["final_return"], row["best"]
        cells = [
            cell(esc(row["algo"]), row["algo"]),
            cell(f"{_fmt(f['mean'])} ± {_fmt(f['std'])}", f["mean"]),
            cell(f"{_fmt(f['iqm'])} [{_fmt(f['iqm_ci'][0])}, {_fmt(f['iqm_ci'][1])}]",
                 f["iqm"]),
            cell(str(row["n_seeds"]), row["n_seeds"]),
            cell(esc(_listing(row["num_updates"])), max(row["num_updates"] or [0])),
            cell(f"{_fmt(raw['mean'])} ± {_fmt(raw['std'])}", raw["mean"]),
        ]
        if grid:
            cells.append(cell(f"{row.get('reaches_goal', 0)}/{row['n_seeds']}",
                              row.get("reaches_goal", 0)))
        cells += [cell(_fmt(best["mean"]), best["mean"]),
                  cell(_fmt(row["seed_updates_per_s"], 0), row["seed_updates_per_s"]),
                  cell(_config_links(index, doc, row), cls="text")]
        rows.append(f'<tr data-algo="{esc(row["algo"])}">' + "".join(cells) + "</tr>")
    return rows


def headers(doc: dict[str, Any]) -> list[tuple[str, str]]:
    cols = [("algorithm", "text"), ("final (mean ± std)", "num"), ("IQM [95% CI]", "num"),
            ("seeds", "num"), ("updates", "num"), ("final return", "num")]
    if doc["dataset"].get("grid"):
        cols.append(("reaches goal", "num"))
    return cols + [("best (secondary)", "num"), ("seed-updates/s", "num"), ("configs", "text")]


def header_items(doc: dict[str, Any], card: str | None) -> list[tuple[str, str]]:
    """The Markdown header's lines, as a definition list."""
    ds, proto = doc["dataset"], doc["protocol"]
    items = [
        ("dataset sha256", f"<code>{esc(ds['sha256'])}</code> (checked against: "
                           f"{esc(ds['sha_source'])})"),
        ("environment", f"<code>{esc(ds['env_id'])}</code>"),
        ("reference scores", esc(
            f"random (ref_min_score) = {_fmt(ds['ref_min_score'], 2)} "
            f"({ds['ref_min_source'] or 'source not recorded'}); expert (ref_max_score) = "
            f"{_fmt(ds['ref_max_score'], 2)} ({ds['ref_max_source'] or 'source not recorded'})")),
        ("protocol", esc(
            f"{_listing(proto.get('num_updates', []))} updates, evaluation every "
            f"{_listing(proto.get('eval_every', []))} updates with "
            f"{_listing(proto.get('eval_episodes', []))} greedy episodes; final score = "
            f"{rule_words(doc)}; precision {_listing(proto.get('precision', []))}")),
        ("offbench version", esc(f"{_listing(doc['offbench_versions'])}; commit: "
                                 f"{_listing(doc['git_commits'])}")),
        ("statistics", esc(doc["statistics"])),
        ("throughput", esc(doc["throughput"])),
    ]
    if doc.get("mixed_protocols"):
        items.append(("MIXED PROTOCOLS", esc(f"built with --allow-mixed, not like for like: "
                                             f"{doc['mixed_protocols']}")))
    if doc.get("label"):
        items.append(("submission", esc(doc["label"])))
    for line in split_lines(proto):  # runs trained on the training split only
        items.append(("split", esc(line.removeprefix("- split: "))))
    for line in grid_lines(doc, None)[:1]:  # the facts; the pictures are on the card
        items.append(("grid world", esc(line.removeprefix("- "))))
    if card:
        items.append(("dataset card", f'<a href="#dataset">{esc(ds["dataset_id"])}</a> (below)'))
    return items


def curve_figures(index: RunIndex, did: str, window: int, reps: int, seed: int
                  ) -> list[tuple[str, Any]]:
    """(figure id, plotly figure) per panel the PNG draws: return, and normalized score
    when every evaluation has one. One legend entry per algorithm; its band and raw dots
    share its legend group, so a click on the entry hides all three."""
    algos = display_order(index.algos(did))
    runs = {a: index.select(did, a) for a in algos}
    with_norm = bool(algos) and all(e.get("normalized") is not None for rs in runs.values()
                                    for r in rs for e in r.evals)
    panels = CURVE_PANELS if with_norm else CURVE_PANELS[:1]
    return [(div, _curve_figure(did, runs, key, label, window, reps, seed))
            for key, label, div in panels]


def _curve_figure(did: str, runs: dict, key: str, label: str, window: int, reps: int,
                  seed: int) -> dict[str, Any]:
    data = [trace for algo, rs in runs.items()
            for trace in _algo_traces(algo, rs, key, label, window, reps, seed,
                                      algo_color(algo))]
    layout = layout_of(f"{did}: {label}<br>mean over seeds, 95% bootstrap band",
                       "gradient updates", f"{label} (centred moving avg, {window} evals)")
    layout["legend"] = {"title": {"text": "click to hide / show"}}
    return {"data": data, "layout": layout}


def _algo_traces(algo: str, rs: list, key: str, label: str, window: int, reps: int,
                 seed: int, color: str) -> list:
    """Band, mean line (the legend entry) and raw means of one algorithm."""
    updates, values, raw = seed_curves(rs, key, window)
    if updates.size == 0:
        return []
    mid, lo, hi = mean_band(values, min(reps, 1000), seed)  # the PNG's band
    x, n, name = [int(u) for u in updates], len(rs), display_label(algo)
    common = {"type": "scatter", "x": x, "legendgroup": algo}
    band = {**common, "x": x + x[::-1], "y": rounded(hi) + rounded(lo)[::-1],
            "fill": "toself", "opacity": 0.2, "line": {"color": color, "width": 0},
            "showlegend": False, "hoverinfo": "skip", "name": f"{name} 95% band"}
    line = {**common, "y": rounded(mid), "mode": "lines", "name": f"{name} (n={n})",
            "line": {"color": color, "width": 2},
            "customdata": [[a, b] for a, b in zip(rounded(lo), rounded(hi), strict=True)],
            "hovertemplate": (f"<b>{esc(name)}</b><br>update %{{x}}<br>{label}: %{{y:.2f}} "
                              f"(smoothed mean of {n} seeds)<br>95% band "
                              "[%{customdata[0]:.2f}, %{customdata[1]:.2f}]<extra></extra>")}
    dots = {**common, "y": rounded(raw.mean(axis=0)), "mode": "markers", "showlegend": False,
            "marker": {"color": color, "size": 5, "opacity": 0.55},
            "name": f"{name} raw mean",
            "hovertemplate": (f"<b>{esc(name)}</b><br>update %{{x}}<br>raw mean {label}: "
                              f"%{{y:.2f}} ({n} seeds)<extra></extra>")}
    return [band, line, dots]


def pairs_matrix(index: RunIndex, doc: dict[str, Any], reps: int, seed: int) -> str:
    """P(row beats column) over seeds (``compare``'s Mann-Whitney statistic), with the CI
    of the difference of means on hover; P(B > A) = 1 - P(A > B), ties counting 1/2."""
    did = doc["dataset"]["dataset_id"]
    algos = [row["algo"] for row in doc["rows"]]  # the table's order: best IQM first
    groups = {a: index.select(did, a) for a in algos}
    if len(algos) < 2 or not all(groups.values()):
        return '<p class="note">Fewer than two algorithms with runs: no pairs to compare.</p>\n'
    found = {(p["a"], p["b"]): p for p in _pairs(groups, algos, doc["score"], reps, seed)}
    rows = []
    for a in algos:
        cells = [cell(esc(a), a)]
        for b in algos:
            cells.append(_pair_cell(found, a, b))
        rows.append("<tr>" + "".join(cells) + "</tr>")
    heads = [("P(row > column)", "text")] + [(b, "num") for b in algos]
    return table(f"pairs-{dataset_folder(did)}", heads, rows, sortable=False)


def _pair_cell(found: dict, a: str, b: str) -> str:
    if a == b:
        return cell("-", cls="diag")
    p = found.get((a, b))
    flip = p is None
    p = p or found[(b, a)]
    prob = 1.0 - p["p_a_beats_b"] if flip else p["p_a_beats_b"]
    sign = -1.0 if flip else 1.0
    lo, hi = sorted(sign * v for v in p["diff_ci"])
    hover = (f"P({a} > {b}) = {prob:.2f}; mean({a}) - mean({b}) = "
             f"{sign * p['diff_mean']:.1f} [95% CI {lo:.1f}, {hi:.1f}]")
    shade = round(255 - 120 * abs(prob - 0.5) * 2)  # 0.5 white, 0 or 1 saturated
    color = f"rgb({shade},255,{shade})" if prob > 0.5 else f"rgb(255,{shade},{shade})"
    return (f'<td data-sort="{prob:.4f}" title="{esc(hover)}" '
            f'style="background:{color}">{prob:.2f}</td>')


def render(doc: dict[str, Any], index: RunIndex | None, card: str | None, window: int,
           reps: int, seed: int, qerror: dict[str, Any] | None = None
           ) -> str:
    """The page's body (the dataset's card, then its runs' configs at the end); ``card``:
    the card's body, for a standard dataset; ``qerror``: the grid world's Q-error
    document, shown after the table."""
    did = doc["dataset"]["dataset_id"]
    unit = "normalized score" if doc["score"] == "normalized" else "return (no reference scores)"
    has_runs = index is not None and bool(index.algos(did))
    body = [dl(header_items(doc, card)), f"<h2>Final scores</h2>\n<p>Scores are the final "
            f"{esc(unit)}. Click a column header to sort.</p>\n",
            table("leaderboard", headers(doc), table_rows(doc, index))]
    if not doc["rows"]:
        body.append("<p>No complete runs.</p>\n")
    body.append(qerror_section.render(qerror, did))
    body.append(ope_section.render(doc))  # only where OPE results exist
    body.append("<h2>Learning curves</h2>\n")
    if has_runs:
        for div, fig in curve_figures(index, did, window, reps, seed):
            body.append(figure(div, fig))
        body.append(f'<p class="note">{esc(doc["curves"])} Hover: the smoothed mean, its '
                    "band and the seed count; click a legend entry to hide an algorithm.</p>\n")
        body += ["<h2>P(A beats B)</h2>\n", pairs_matrix(index, doc, reps, seed),
                 '<p class="note">Cell = P(row algorithm > column algorithm): the chance '
                 "that a random seed of one beats a random seed of the other on the final "
                 "score (Mann-Whitney U / n_A n_B, ties 1/2), as <code>offbench compare</code>"
                 " reports it; hover a cell for mean(A) - mean(B) with its 95% bootstrap "
                 "CI.</p>\n"]
    else:
        body.append("<p>The runs behind this table are not in the runs folder the site was "
                    "built from: no curves.</p>\n")
    body.append(_excluded(doc["excluded"]))
    if card:
        body.append(f'<h2 id="dataset">The dataset</h2>\n{card}')
    if index is not None and any(index.select(did, row["algo"]) for row in doc["rows"]):
        body.append(configs_section(index, did, [row["algo"] for row in doc["rows"]]))
    return "".join(body)


def _excluded(excluded: list[dict[str, Any]]) -> str:
    if not excluded:
        return "<p>Excluded runs: none.</p>\n"
    items = "".join(f"<li><code>{esc(e['path'])}</code>: {esc(e['reason'])}</li>\n"
                    for e in excluded)
    return f"<h2>Excluded runs (not averaged in)</h2>\n<ul>\n{items}</ul>\n"
