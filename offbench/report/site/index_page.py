"""The site's front page: the datasets x algorithms matrix (``site.front``), the aggregate
IQM across datasets and per quality level, performance profiles and the probability of
improvement, then every (algorithm, dataset) row as a flat list (sortable, filterable by
environment and quality level) and the list of dataset cards. Numbers are the
per-dataset JSON documents', ``leaderboard.aggregate``'s and ``overview``'s; algorithms
in the registry's fixed order everywhere, each in its one colour (``palette``)."""

from __future__ import annotations

from typing import Any

from offbench.data import measures
from offbench.report import measures_plot
from offbench.report.leaderboard import (
    _fmt,
    aggregate,
    docs_rule,
    level_aggregates,
    quality,
    stats_note,
)
from offbench.report.overview import board_algos
from offbench.report.palette import algo_color
from offbench.report.site import cards, dataset_page, front
from offbench.report.site.html import cell, esc, figure, layout_of, rounded, table

RESULT_HEADERS = [("algorithm", "text"), ("dataset", "text"), ("environment", "text"),
                  ("quality", "text"), ("score", "text"), ("IQM", "num"),
                  ("95% CI", "num"), ("mean ± std", "num"), ("seeds", "num")]


def env_of(doc: dict[str, Any]) -> str:
    return str(doc["dataset"].get("env_id") or "unknown")


def result_rows(docs: list[dict[str, Any]]) -> list[str]:
    """One row per (algorithm, dataset); data-env and data-quality feed the filters."""
    rows = []
    for doc in docs:
        did = doc["dataset"]["dataset_id"]
        link = f'<a href="{esc(dataset_page.page_name(did))}">{esc(did)}</a>'
        for row in doc["rows"]:
            f = row["final"]
            cells = [cell(esc(row["algo"]), row["algo"]), cell(link, did, "text"),
                     cell(esc(env_of(doc)), cls="text"), cell(esc(quality(did)), cls="text"),
                     cell(esc(doc["score"]), cls="text"), cell(_fmt(f["iqm"]), f["iqm"]),
                     cell(f"[{_fmt(f['iqm_ci'][0])}, {_fmt(f['iqm_ci'][1])}]", f["iqm_ci"][0]),
                     cell(f"{_fmt(f['mean'])} ± {_fmt(f['std'])}", f["mean"]),
                     cell(str(row["n_seeds"]), row["n_seeds"])]
            rows.append(f'<tr data-env="{esc(env_of(doc))}" data-quality='
                        f'"{esc(quality(did))}">' + "".join(cells) + "</tr>")
    return rows


def _select(key: str, label: str, values: list[str]) -> str:
    options = "".join(f'<option value="{esc(v)}">{esc(v)}</option>' for v in values)
    return (f'<label>{esc(label)} <select data-filter="{key}" data-table="results" '
            f'id="filter-{key}"><option value="">all</option>{options}</select></label>')


def aggregate_section(docs: list[dict[str, Any]], reps: int, seed: int) -> str:
    agg = aggregate(docs, reps, seed)
    n_norm = sum(d["score"] == "normalized" for d in docs)
    algos = [a for a in board_algos(docs) if a in agg]  # the matrix's order, not by rank
    rows = []
    for a in algos:
        iqm, (lo, hi), n = agg[a]["iqm"], agg[a]["iqm_ci"], agg[a]["datasets"]
        rows.append(f"<tr>{cell(front.swatch(a) + esc(a), a)}{cell(_fmt(iqm), iqm)}"
                    f"{cell(f'[{_fmt(lo)}, {_fmt(hi)}]', lo)}{cell(f'{n}/{n_norm}', n)}"
                    f"{cell(str(agg[a]['runs']), agg[a]['runs'])}</tr>")
    heads = [("algorithm", "text"), ("aggregate IQM", "num"), ("95% CI", "num"),
             ("datasets", "num"), ("runs", "num")]
    html = ['<h2 id="aggregate">Aggregate across datasets</h2>\n',
            f"<p>The IQM of every seed's final normalized score on the {n_norm} dataset(s) "
            "with reference scores, its 95% CI resampling seeds within each dataset.</p>\n",
            table("aggregate", heads, rows)]
    if algos:
        bars = {"type": "bar", "x": algos, "y": [agg[a]["iqm"] for a in algos],
                "marker": {"color": [algo_color(a) for a in algos]}, "name": "aggregate IQM",
                "error_y": {"type": "data", "symmetric": False,
                            "array": rounded([agg[a]["iqm_ci"][1] - agg[a]["iqm"]
                                              for a in algos]),
                            "arrayminus": rounded([agg[a]["iqm"] - agg[a]["iqm_ci"][0]
                                                   for a in algos])},
                "hovertemplate": "%{x}: IQM %{y:.1f}<extra></extra>"}
        runs = sum(agg[a]["runs"] for a in algos)
        layout = layout_of(f"Aggregate IQM with 95% CI<br>normalized score, {n_norm} datasets,"
                           f" {runs} runs", "algorithm", "normalized score")
        html.append(figure("aggregate-plot", {"data": [bars], "layout": layout}))
    return "".join(html)


def levels_section(docs: list[dict[str, Any]], reps: int, seed: int) -> str:
    """The README's per-quality-level aggregate (``leaderboard.level_aggregates``)."""
    levels = level_aggregates(docs, reps, seed)
    if not levels:
        return ""
    algos = [a for a in board_algos(docs) if any(a in agg for agg in levels.values())]
    heads = [("algorithm", "text")] + [(f"{lv} IQM [95% CI]", "num") for lv in levels]
    rows = []
    for a in algos:
        cells = [cell(front.swatch(a) + esc(a), a)]
        for agg in levels.values():
            x = agg.get(a)
            cells.append(cell("-", cls="num") if x is None else cell(
                f"{_fmt(x['iqm'])} [{_fmt(x['iqm_ci'][0])}, {_fmt(x['iqm_ci'][1])}]", x["iqm"]))
        rows.append("<tr>" + "".join(cells) + "</tr>")
    counts = ", ".join(f"{lv}: {max(x['datasets'] for x in agg.values())}"
                       for lv, agg in levels.items())
    return ('<h2 id="levels">Aggregate per quality level</h2>\n'
            "<p>The same pooled IQM over the datasets "
            f"of one level (datasets per level: {esc(counts)}).</p>\n"
            + table("levels", heads, rows))


def cards_section(entries: dict[str, dict[str, Any]], boards: set[str]) -> str:
    rows = []
    for did in sorted(entries):
        e = entries[did]
        size = sum(f.get("size", 0) for f in e.get("files", {}).values())
        board = (f'<a href="{esc(dataset_page.page_name(did))}">results</a>'
                 if did in boards else "-")
        card = (f"{dataset_page.page_name(did)}#dataset" if did in boards
                else cards.page_name(did))
        link = f'<a href="{esc(card)}">{esc(did)}</a>'
        steps, episodes = e.get("total_steps"), e.get("total_episodes")
        m = measures.standard_fields(did, e)
        tq, saco = (_measure_cell(m[k]) for k in ("tq", "saco"))
        rows.append(f"<tr>{cell(link, did)}{cell(esc(e.get('env_id')), cls='text')}"
                    f"{cell(esc(quality(did)), cls='text')}{cell(str(steps), steps)}"
                    f"{cell(str(episodes), episodes)}{tq}{saco}{cell(str(size), size)}"
                    f"{cell(board, cls='text')}</tr>")
    heads = [("dataset", "text"), ("environment", "text"), ("quality", "text"),
             ("steps", "num"), ("episodes", "num"), ("TQ", "num"), ("SACo", "num"),
             ("size (bytes)", "num"), ("leaderboard", "text")]
    return ('<h2 id="datasets">Datasets</h2>\n'
            "<p>A card per standard dataset: spaces, returns, reference "
            "scores, checksums and the commands that make and fetch it. TQ and SACo are "
            "the dataset measures of Schweighofer et al. (2022); each card gives their "
            "bases.</p>\n"
            + table("datasets", heads, rows))


def _measure_cell(value: float | None) -> str:
    return cell("n/a", -1) if value is None else cell(f"{value:.3f}", value)


def measures_section(docs: list[dict[str, Any]], entries: dict[str, dict[str, Any]]) -> str:
    """Each algorithm's score in the (SACo, TQ) plane; nothing without a standard board."""
    pts = measures_plot.points(docs, entries)
    if not pts:
        return ""
    return ('<h2 id="measures">Score by dataset measures (TQ, SACo)</h2>\n'
            "<p>Schweighofer et al. (2022) describe a dataset by its trajectory quality "
            "(TQ: the mean episode return, 0 at the random reference and 1 at the expert "
            "one) and its state-action coverage (SACo: unique (state, action) pairs over "
            "those of the environment's dqlrnd dataset, the grid world's full-coverage one; "
            "continuous states counted in 100 bins per dimension). Each panel is one "
            "algorithm, each marker a dataset coloured by the algorithm's final score (IQM "
            "over seeds); n/a: one-step samples, which have no TQ. Hover for the "
            "dataset.</p>\n" + figure("measures-plot", measures_plot.plotly_figure(pts)))


SECTIONS = (("matrix", "matrix"), ("aggregate", "aggregate"), ("levels", "per level"),
            ("profiles", "profiles"), ("improvement", "P(improvement)"),
            ("measures", "TQ / SACo"), ("all-rows", "all rows"), ("datasets", "datasets"))


def all_rows_section(docs: list[dict[str, Any]]) -> str:
    """The flat list, one row per (algorithm, dataset): the second view of the matrix."""
    envs = sorted({env_of(d) for d in docs if d["rows"]})
    levels = sorted({quality(d["dataset"]["dataset_id"]) for d in docs if d["rows"]})
    return "".join([
        '<h2 id="all-rows">All rows</h2>\n<p>Every algorithm on every dataset, one row '
        "each: the IQM of its final score over seeds with a 95% bootstrap CI (normalized "
        "score, raw return where a dataset has no reference scores). Click a column header "
        "to sort; click a dataset for its table, curves and runs.</p>\n",
        '<p class="filters">', _select("env", "environment", envs),
        _select("quality", "quality level", levels), "</p>\n",
        table("results", RESULT_HEADERS, result_rows(docs))])


def render(docs: list[dict[str, Any]], entries: dict[str, dict[str, Any]], reps: int,
           seed: int) -> str:
    sections = "".join([
        front.matrix_section(docs),
        aggregate_section(docs, reps, seed),
        levels_section(docs, reps, seed),
        front.profiles_section(docs, reps, seed),
        front.improvement_section(docs, reps, seed),
        measures_section(docs, entries),
        all_rows_section(docs),
        cards_section(entries, {d["dataset"]["dataset_id"] for d in docs}),
    ])
    # a board without (say) reference scores has no per-level table: no link to it
    links = " ".join(f'<a href="#{k}">{esc(label)}</a>' for k, label in SECTIONS
                     if f'id="{k}"' in sections)
    return "".join([
        "<p>Built by <code>offbench leaderboard build</code> from the recorded runs; the "
        "same numbers as the Markdown tables beside it.</p>\n",
        f'<p class="note">{esc(stats_note(reps, seed, docs_rule(docs)))}</p>\n',
        "".join(f'<p class="submission">Submission: {esc(x)}</p>\n'
                for x in sorted({d["label"] for d in docs if d.get("label")})),
        f'<nav class="sections" aria-label="sections">{links}</nav>\n',
        sections,
    ])
