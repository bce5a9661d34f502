"""The site's static files: plotly's offline bundle (copied once, from the plotly wheel),
a small stylesheet and the script that draws figures, sorts tables and filters rows."""

from __future__ import annotations

from pathlib import Path

import plotly

from offbench.errors import InvalidInputError


def plotly_bundle() -> Path:
    """plotly.js as the plotly Python package ships it (``package_data/plotly.min.js``)."""
    path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    if not path.is_file():
        raise InvalidInputError(f"plotly's offline bundle is missing ({path}); reinstall "
                                "plotly: pip install --force-reinstall plotly")
    return path


CSS = """\
*, *::before, *::after { box-sizing: border-box; }
body { font-family: system-ui, sans-serif; margin: 0; color: #222; background: #fff; }
nav { background: #24292f; padding: 0.6em 1.2em; }
nav a { color: #fff; text-decoration: none; font-weight: 600; }
main { padding: 0.5em 1.5em 3em; max-width: 1400px; }
h1 { font-size: 1.5em; overflow-wrap: anywhere; } h2 { font-size: 1.2em; margin-top: 1.6em; }
h3 { font-size: 1.05em; }
p, li { overflow-wrap: anywhere; }
.scroll { max-width: 100%; overflow-x: auto; position: relative; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #d0d7de; padding: 0.3em 0.6em; text-align: right; }
th:first-child, td:first-child, td.text, th[data-type="text"] { text-align: left; }
td:first-child a, th.id a { overflow-wrap: anywhere; }
thead th { background: #f6f8fa; }
table.sortable th { cursor: pointer; user-select: none; }
table.sortable th[aria-sort="ascending"]::after { content: " \\25B2"; }
table.sortable th[aria-sort="descending"]::after { content: " \\25BC"; }
tr.hidden { display: none; }
nav.sections { background: none; padding: 0.2em 0; display: flex; flex-wrap: wrap; gap: 0.3em 1em; }
nav.sections a { color: #0969da; font-weight: 500; }
.legend { list-style: none; padding: 0; margin: 0.4em 0; display: flex; flex-wrap: wrap; gap: 0.3em 1.2em; }
.swatch { display: inline-block; width: 0.8em; height: 0.8em; margin-right: 0.35em;
          border-radius: 2px; vertical-align: -0.05em; }
/* numbers never break inside a cell: a wide table scrolls in its box instead */
.scroll td:not(.text) { white-space: nowrap; }
table.matrix td a { color: inherit; text-decoration: none; display: block; }
table.matrix td small.ci { display: block; color: #57606a; font-size: 0.78em; }
table.matrix td.best { font-weight: 700; background: #fff8c5; }
table.matrix td.best small.ci { font-weight: 400; }
table.matrix td.missing { color: #8c959f; }
table.matrix tr.group th { background: #eaeef2; text-align: left; }
table.matrix th.id { font-weight: 500; text-align: left; }
/* the dataset column stays in view while the algorithms scroll past it */
table.matrix th.id, table.matrix thead th:first-child { position: sticky; left: 0; z-index: 1; }
table.matrix th.id { background: #fff; }
.star { color: #9a6700; margin-left: 0.15em; }
.sr { position: absolute; width: 1px; height: 1px; overflow: hidden; clip: rect(0 0 0 0);
      white-space: nowrap; }
.plot { width: 100%; max-width: 1100px; height: 460px; }
.filters label { margin-right: 1.2em; display: inline-block; }
.note { color: #57606a; font-size: 0.88em; max-width: 1100px; }
dl { display: grid; grid-template-columns: max-content minmax(0, 1fr); gap: 0.3em 1.2em; }
dt { font-weight: 600; } dd { margin: 0; min-width: 0; overflow-wrap: anywhere; }
code, pre { background: #f6f8fa; padding: 0.1em 0.3em; border-radius: 4px; }
code { overflow-wrap: anywhere; }
pre { padding: 0.6em; overflow-x: auto; white-space: pre-wrap; overflow-wrap: anywhere;
      max-width: 100%; }
img.map { max-width: 100%; border: 1px solid #d0d7de; }
img { max-width: 100%; height: auto; }
@media (max-width: 640px) {
  main { padding: 0.5em 0.7em 2em; }
  dl { grid-template-columns: minmax(0, 1fr); gap: 0.1em; }
  dd { margin-bottom: 0.5em; }
  .plot { height: 400px; }
}
"""

# Figures: drawn from their JSON, narrowed below 600 px. Sorting: a header click sorts the body rows by each cell's data-sort (else its text),
# numerically for data-type="num", and flips the direction on a second click. Filtering:
# a <select data-filter="KEY" data-table="ID"> hides the rows whose data-KEY differs.
JS = """\
"use strict";
(function () {
  function drawFigures() {
    document.querySelectorAll("div.plot[data-figure]").forEach(function (div) {
      var spec = JSON.parse(document.getElementById(div.dataset.figure).textContent);
      if (div.clientWidth < 600) { narrow(spec); }
      Plotly.newPlot(div, spec.data, spec.layout,
                     {displaylogo: false, responsive: true, showSendToCloud: false});
    });
  }
  // A phone's width: the legend goes under the plot (beside it, it takes half the
  // width) and the title shrinks, so neither is clipped at 400 px.
  function narrow(spec) {
    var layout = spec.layout;
    var entries = spec.data.filter(function (t) { return t.showlegend !== false; }).length;
    var rows = entries > 1 ? Math.ceil(entries / 2) : 0;
    layout.legend = Object.assign({}, layout.legend || {},
                                  {orientation: "h", x: 0, xanchor: "left", y: 0,
                                   yref: "container", yanchor: "bottom", title: {text: ""}});
    layout.title = Object.assign({}, layout.title || {}, {font: {size: 11}});
    layout.margin = {l: 10, r: 10, t: 56, b: 10 + 24 * rows};
  }
  function key(row, col, numeric) {
    var td = row.children[col];
    var v = td.hasAttribute("data-sort") ? td.getAttribute("data-sort") : td.textContent;
    if (!numeric) { return v.trim().toLowerCase(); }
    var x = parseFloat(v);
    return isNaN(x) ? -Infinity : x;
  }
  function sortBy(th) {
    var table = th.closest("table"), body = table.tBodies[0];
    var col = Array.prototype.indexOf.call(th.parentNode.children, th);
    var numeric = th.dataset.type === "num";
    var dir = th.getAttribute("aria-sort") === "ascending" ? -1 : 1;
    table.querySelectorAll("th").forEach(function (h) { h.removeAttribute("aria-sort"); });
    th.setAttribute("aria-sort", dir === 1 ? "ascending" : "descending");
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var ka = key(a, col, numeric), kb = key(b, col, numeric);
      return ka < kb ? -dir : ka > kb ? dir : 0;  // stable: ties keep their order
    });
    rows.forEach(function (r) { body.appendChild(r); });
  }
  function applyFilters(tableId) {
    var selects = document.querySelectorAll('select[data-table="' + tableId + '"]');
    document.getElementById(tableId).tBodies[0].querySelectorAll("tr").forEach(function (r) {
      var shown = true;
      selects.forEach(function (s) {
        if (s.value && r.dataset[s.dataset.filter] !== s.value) { shown = false; }
      });
      r.classList.toggle("hidden", !shown);
    });
  }
  document.addEventListener("DOMContentLoaded", function () {
    document.querySelectorAll("table.sortable th").forEach(function (th) {
      th.addEventListener("click", function () { sortBy(th); });
    });
    document.querySelectorAll("select[data-filter]").forEach(function (s) {
      s.addEventListener("change", function () { applyFilters(s.dataset.table); });
    });
    if (window.Plotly) { drawFigures(); }
  });
})();
"""
