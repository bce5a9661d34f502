"""A grid-world dataset page's Q-error tables: the ``<stem>-qerror.json`` that ``offbench
qerror`` wrote beside the leaderboard tables, laid out as its Markdown is (against Q*,
against Q_bc, the greedy policy from the start), cell for cell."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from offbench.report.leaderboard import QERROR_SUFFIX, slug
from offbench.report.qerror import BC_METRICS, KIND, LABELS, METRICS, cell_text
from offbench.report.site.html import esc, table


def read_qerror(out: Path, dataset_id: str) -> dict[str, Any] | None:
    """The dataset's Q-error document in ``out``, or None (none written, or not one)."""
    path = out / f"{slug(dataset_id)}{QERROR_SUFFIX}.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = isinstance(doc, dict) and doc.get("kind") == KIND and isinstance(doc.get("rows"), list)
    return doc if ok else None


def _error_rows(doc: dict[str, Any], keys: tuple[str, ...]) -> list[str]:
    rows = []
    for row in doc["rows"]:
        cells = [esc(row["algo"]), str(len(row["seeds"])),
                 esc(", ".join(map(str, row["num_updates"])))]
        cells += [esc(cell_text(row[k])) for k in keys]
        rows.append(f'<tr data-algo="{esc(row["algo"])}">'
                    + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return rows


def _greedy_rows(doc: dict[str, Any]) -> list[str]:
    return [f'<tr data-algo="{esc(r["algo"])}"><td>{esc(r["algo"])}</td>'
            f"<td>{esc(r['reaches_goal'])}/{len(r['seeds'])}</td>"
            f"<td class=\"text\">{esc(', '.join(map(str, r['greedy_outcome'])))}</td>"
            f"<td class=\"text\">{esc(', '.join(f'{x:g}' for x in r['greedy_return']))}</td>"
            "</tr>"
            for r in doc["rows"]]


def render(doc: dict[str, Any] | None, dataset_id: str) -> str:
    """The section, or "" without a document; a document this code cannot lay out is said
    in one line rather than stopping the whole site."""
    if doc is None:
        return ""
    stem = esc(f"{slug(dataset_id)}{QERROR_SUFFIX}")
    try:
        heads = [("algorithm", "text"), ("seeds", "num"), ("updates", "num")]
        star = table("qerror-star", heads + [(LABELS[k], "num") for k in METRICS],
                     _error_rows(doc, METRICS), sortable=False)
        bc = table("qerror-bc", heads + [(LABELS[k.removeprefix("bc_")], "num")
                                         for k in BC_METRICS],
                   _error_rows(doc, BC_METRICS), sortable=False)
        greedy = table("qerror-greedy", [("algorithm", "text"), ("seeds reaching the goal",
                                                                  "num"),
                                         ("outcome per seed", "text"),
                                         ("return per seed", "text")],
                       _greedy_rows(doc), sortable=False)
    except (KeyError, TypeError, ValueError, AttributeError):
        return (f'<h2 id="qerror">Q error</h2>\n<p class="note">{stem}.json is not a Q-error '
                "table this version can show; rerun <code>offbench qerror</code>.</p>\n")
    return ('<h2 id="qerror">Q error against exact Q* and Q_bc</h2>\n<p>From '
            f"<code>{stem}.json</code>, written by <code>offbench qerror</code>: total error "
            "= sum over (state, action) pairs of |Q - R|, overestimation = mean of Q - R "
            "(positive: Q too high), mean ± std over seeds; R is the true optimum Q* or the "
            "batch-constrained optimum Q_bc.</p>\n<h3>Against Q* (the true optimum)</h3>\n"
            f"{star}<h3>Against Q_bc (the batch-constrained optimum)</h3>\n{bc}"
            f"<h3>Greedy policy from the start (exact model)</h3>\n{greedy}")
