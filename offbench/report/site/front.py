"""The front page's researcher views: the datasets x algorithms matrix (best per row
marked), the colour legend every page shares, performance profiles and the probability
of improvement. The numbers are ``report.overview``'s; this module only lays them out."""

from __future__ import annotations

from typing import Any

from offbench.report import overview
from offbench.report.leaderboard import _fmt
from offbench.report.palette import algo_color
from offbench.report.site import dataset_page
from offbench.report.site.html import esc, figure, layout_of, rounded, table

STAR = '<span class="star" aria-hidden="true">\u2605</span><span class="sr"> (best)</span>'


def swatch(algo: str) -> str:
    """The algorithm's colour as a small square, beside its name."""
    return (f'<span class="swatch" style="background:{algo_color(algo)}" '
            f'data-color="{algo_color(algo)}"></span>')


def legend(algos: list[str]) -> str:
    items = "".join(f'<li data-algo="{esc(a)}">{swatch(a)}{esc(a)}</li>' for a in algos)
    return f'<ul class="legend" aria-label="algorithm colours">{items}</ul>\n'


def _matrix_cell(row: dict[str, Any], algo: str) -> str:
    c = row["cells"].get(algo)
    if c is None:
        return f'<td class="num missing" data-algo="{esc(algo)}">-</td>'
    did, (lo, hi) = row["dataset"], c["iqm_ci"]
    best = algo in row["best"]
    ci = f"[{_fmt(lo)}, {_fmt(hi)}]"
    title = (f"{algo} on {did}: IQM {_fmt(c['iqm'])}, 95% CI {ci}, {c['n_seeds']} seeds"
             + (" (best in this row)" if best else ""))
    value = f'<span class="v">{_fmt(c["iqm"])}</span>{STAR if best else ""}'
    return (f'<td class="num{" best" if best else ""}" data-algo="{esc(algo)}" '
            f'data-iqm="{esc(c["iqm"])}" title="{esc(title)}">'
            f'<a href="{esc(dataset_page.page_name(did))}">{value}'
            f'<small class="ci">{esc(ci)}</small></a></td>')


def _matrix_body(group: dict[str, Any], algos: list[str]) -> str:
    rows = [f'<tr class="group"><th colspan="{len(algos) + 1}" scope="rowgroup">'
            f"{esc(group['env'])}</th></tr>"]
    for row in group["rows"]:
        unit = "" if row["score"] == "normalized" else ' <small class="unit">(return)</small>'
        head = (f'<th scope="row" class="id"><a href="{esc(dataset_page.page_name(row["dataset"]))}'
                f'" title="{esc(row["dataset"])}">{esc(row["level"])}</a>{unit}</th>')
        rows.append(f'<tr data-dataset="{esc(row["dataset"])}">{head}'
                    + "".join(_matrix_cell(row, a) for a in algos) + "</tr>")
    return "<tbody>\n" + "\n".join(rows) + "\n</tbody>\n"


def matrix_section(docs: list[dict[str, Any]]) -> str:
    algos, groups = overview.board_algos(docs), overview.matrix(docs)
    if not groups:
        return ""
    heads = "".join(f'<th scope="col" data-algo="{esc(a)}">{swatch(a)}{esc(a)}</th>'
                    for a in algos)
    return ('<h2 id="matrix">Datasets x algorithms</h2>\n<p>Each cell: the IQM of the final '
            "normalized score over seeds (raw return where a dataset has no reference "
            "scores), its 95% bootstrap CI beneath; hover for the seed count, click for the "
            f"dataset's page. {STAR.replace('(best)', 'best')} marks the best of each row "
            "(every algorithm tied with it at the printed precision).</p>\n"
            + legend(algos) + '<div class="scroll">\n<table id="matrix-table" class="matrix">'
            f'\n<thead><tr><th scope="col">dataset</th>{heads}</tr></thead>\n'
            + "".join(_matrix_body(g, algos) for g in groups) + "</table>\n</div>\n")


def _runs_phrase(entry: dict[str, Any]) -> str:
    per = entry["runs"] / entry["datasets"]
    seeds = f"{per:g}" if per == int(per) else f"{per:.1f} (mean)"
    return f"{entry['datasets']} datasets x {seeds} seeds = {entry['runs']} runs"


def profiles_section(docs: list[dict[str, Any]], reps: int, seed: int) -> str:
    prof = overview.profiles(docs, reps, seed)
    if not prof:
        return ""
    taus, data = prof["taus"], []
    counts = {a: _runs_phrase(e) for a, e in prof["algos"].items()}
    for algo, e in prof["algos"].items():
        color, group = algo_color(algo), {"legendgroup": algo, "x": taus}
        data.append({**group, "type": "scatter", "x": taus + taus[::-1],
                     "y": e["hi"] + e["lo"][::-1], "fill": "toself", "opacity": 0.2,
                     "line": {"color": color, "width": 0}, "showlegend": False,
                     "hoverinfo": "skip", "name": f"{algo} 95% band"})
        data.append({**group, "type": "scatter", "mode": "lines", "y": e["fraction"],
                     "name": f"{algo} ({e['runs']} runs)", "line": {"color": color, "width": 2},
                     "hovertemplate": f"<b>{esc(algo)}</b><br>score > %{{x:.1f}}: "
                                      "%{y:.2f} of runs<extra></extra>"})
    same = len(set(counts.values())) == 1
    n_text = next(iter(counts.values())) if same else "runs per algorithm in the legend"
    layout = layout_of(f"Performance profiles<br>normalized score, {n_text}",
                       "normalized score tau", "fraction of runs with score > tau")
    layout["yaxis"]["range"] = [0, 1.02]
    detail = "; ".join(f"{esc(a)}: {esc(c)}" for a, c in counts.items())
    return ('<h2 id="profiles">Performance profiles</h2>\n<p>For each threshold tau, the '
            "fraction of an algorithm's runs (every seed of every dataset with reference "
            "scores) whose final normalized score is above tau; a curve above another is "
            "better at every threshold. Shaded: 95% bootstrap band, seeds resampled within "
            f"each dataset. Runs: {detail}.</p>\n"
            + figure("profile-plot", {"data": data, "layout": layout}))


def _improvement_table(imp: dict[str, Any]) -> str:
    ref, rows = imp["reference"], []
    for r in imp["rows"]:
        ci = f"[{r['ci'][0]:.2f}, {r['ci'][1]:.2f}]"
        rows.append(f'<tr data-algo="{esc(r["algo"])}"><td>{swatch(r["algo"])}{esc(r["algo"])}'
                    f'</td><td data-sort="{r["p"]}">{r["p"]:.2f}</td><td data-sort="'
                    f'{r["ci"][0]}">{ci}</td><td data-sort="{r["datasets"]}">{r["datasets"]}'
                    f'</td><td data-sort="{r["runs"]}">{r["ref_runs"]} vs {r["runs"]}</td></tr>')
    heads = [("X", "text"), (f"P({ref} > X)", "num"), ("95% CI", "num"),
             ("datasets", "num"), (f"runs ({ref} vs X)", "num")]
    return table("improvement", heads, rows)


def improvement_section(docs: list[dict[str, Any]], reps: int, seed: int) -> str:
    imp = overview.improvement(docs, reps, seed)
    if not imp or not imp["rows"]:
        return ""
    ref, rows = imp["reference"], imp["rows"]
    algos = [r["algo"] for r in rows]
    bars = {"type": "bar", "orientation": "h", "y": algos, "x": [r["p"] for r in rows],
            "marker": {"color": [algo_color(a) for a in algos]}, "name": f"P({ref} > X)",
            "error_x": {"type": "data", "symmetric": False,
                        "array": rounded([r["ci"][1] - r["p"] for r in rows]),
                        "arrayminus": rounded([r["p"] - r["ci"][0] for r in rows])},
            "customdata": [[r["datasets"], r["runs"]] for r in rows],
            "hovertemplate": (f"P({esc(ref)} > %{{y}}) = %{{x:.2f}}<br>%{{customdata[0]}} "
                              "datasets, %{customdata[1]} runs of X<extra></extra>")}
    n = rows[0]["datasets"] if len({r["datasets"] for r in rows}) == 1 else None
    scope = f"{n} datasets" if n else "the datasets both ran (see the table)"
    layout = layout_of(f"P({esc(ref)} > X)<br>normalized score, mean over {scope}",
                       f"probability that {ref} beats X", "")
    layout["xaxis"]["range"] = [0, 1]
    layout["yaxis"]["autorange"] = "reversed"
    layout["shapes"] = [{"type": "line", "x0": 0.5, "x1": 0.5, "y0": 0, "y1": 1,
                         "yref": "paper", "line": {"color": "#888", "dash": "dot"}}]
    return (f'<h2 id="improvement">Probability of improvement</h2>\n<p>P({esc(ref)} &gt; X): '
            f"on each dataset with reference scores that both ran, the chance that a random "
            f"seed of {esc(ref)} beats a random seed of X on the final normalized score "
            "(Mann-Whitney U / (n m), ties 1/2), averaged over those datasets; the bar's "
            "whisker is its 95% bootstrap CI (seeds of each side resampled within each "
            "dataset). Above 0.5: the reference tends to win.</p>\n"
            + figure("improvement-plot", {"data": [bars], "layout": layout})
            + _improvement_table(imp))
