"""The HTML pieces every page of the site shares: the skeleton, tables, embedded figures.

Pages are plain strings built here, never by a template engine: the bytes are then a
function of the numbers alone (no ids drawn at random, as ``plotly.io.to_html`` draws
them), which is what lets a rebuild reproduce the site byte for byte.
"""

from __future__ import annotations

import html
import json
from typing import Any

import numpy as np

ASSETS = "assets"


def esc(text: Any) -> str:
    """Text for HTML content or a quoted attribute."""
    return html.escape(str(text), quote=True)


def script_json(obj: Any) -> str:
    """JSON safe inside ``<script type="application/json">``: no '<' can close the tag."""
    return json.dumps(obj, sort_keys=True, ensure_ascii=False,
                      separators=(",", ":")).replace("<", "\\u003c")


def rounded(values, nd: int = 4) -> list[float | None]:
    """Plot data as short, platform-independent numbers (a NaN becomes a gap)."""
    arr = np.asarray(values, dtype=np.float64)
    return [None if not np.isfinite(v) else round(float(v), nd) for v in arr]


def page(title: str, body: str, root: str, plots: bool = False) -> str:
    """A whole page; ``root`` is the relative path from the page to the site's root."""
    plotly = f'<script src="{root}{ASSETS}/plotly.min.js"></script>\n' if plots else ""
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
        f"<title>{esc(title)}</title>\n"
        # an empty icon: a browser asks for /favicon.ico otherwise, a 404 on any server
        "<link rel=\"icon\" href=\"data:,\">\n"
        f"<link rel=\"stylesheet\" href=\"{root}{ASSETS}/site.css\">\n{plotly}"
        f"<script src=\"{root}{ASSETS}/site.js\" defer></script>\n</head>\n<body>\n"
        f"<nav><a href=\"{root}index.html\">offbench leaderboards</a></nav>\n"
        f"<main>\n<h1>{esc(title)}</h1>\n{body}</main>\n</body>\n</html>\n"
    )


def figure(div_id: str, fig: dict[str, Any]) -> str:
    """A plotly.js figure ({"data": traces, "layout": ...}, plain JSON: building it with
    plotly's Python objects costs seconds of validation per page) as a div plus its JSON;
    site.js draws every such div on load."""
    return (f'<div class="plot" id="{esc(div_id)}" data-figure="{esc(div_id)}-data"></div>\n'
            f'<script type="application/json" id="{esc(div_id)}-data">{script_json(fig)}'
            "</script>\n")


def layout_of(title: str, x_title: str, y_title: str) -> dict[str, Any]:
    """The layout every figure shares: white background, light grid, titled axes."""
    axis = {"gridcolor": "#e5e5e5", "zerolinecolor": "#c8c8c8", "automargin": True}
    return {"title": {"text": title, "font": {"size": 14}}, "hovermode": "closest",
            "margin": {"t": 60}, "paper_bgcolor": "#ffffff", "plot_bgcolor": "#ffffff",
            "xaxis": {**axis, "title": {"text": x_title}},
            "yaxis": {**axis, "title": {"text": y_title}}}


def cell(text: Any, sort: Any = None, cls: str = "") -> str:
    """A table cell; ``sort`` is the value a click on the column header sorts by."""
    attrs = "" if sort is None else f' data-sort="{esc(sort)}"'
    attrs += f' class="{cls}"' if cls else ""
    return f"<td{attrs}>{text}</td>"


def table(table_id: str, headers: list[tuple[str, str]], rows: list[str],
          sortable: bool = True) -> str:
    """``headers``: (label, "num" or "text"): how the column sorts. ``rows``: <tr> strings."""
    cls = ' class="sortable"' if sortable else ""
    head = "".join(f'<th data-type="{kind}" scope="col">{esc(label)}</th>'
                   for label, kind in headers)
    # inside its own scrolling box: a wide table scrolls there, never the page (400 px)
    return (f'<div class="scroll">\n<table id="{esc(table_id)}"{cls}>\n<thead><tr>{head}'
            '</tr></thead>\n<tbody>\n' + "\n".join(rows) + "\n</tbody>\n</table>\n</div>\n")


def dl(items: list[tuple[str, str]]) -> str:
    """A definition list of (term, already-escaped HTML) pairs."""
    return "<dl>\n" + "".join(f"<dt>{esc(k)}</dt><dd>{v}</dd>\n" for k, v in items) + "</dl>\n"


def code(text: str) -> str:
    return f"<code>{esc(text)}</code>"
