"""The site's static files: plotly's offline bundle (copied once, from the plotly wheel),
a small stylesheet and the script that draws figures, sorts tables and filters rows."""

from __future__ import annotations

from pathlib import Path

from offbench.errors import InvalidInputError


def plotly_bundle() -> Path:
    """plotly.js as the plotly Python package ships it (``package_data/plotly.min.js``)."""
    try:
        import plotly
    except ImportError:
        raise InvalidInputError("the leaderboard site needs plotly: pip install 'plotly>=5'"
                                ) from None
    path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    if not path.is_file():
        raise InvalidInputError(f"plotly's offline bundle is missing ({path}); reinstall "
                                "plotly: pip install --force-reinstall plotly")
    return path


CSS = """\
body { font-family: system-ui, sans-serif; margin: 0; color: #222; background: #fff; }
nav { background: #24292f; padding: 0.6em 1.2em; }
nav a { color: #fff; text-decoration: none; font-weight: 600; }
main { padding: 0.5em 1.5em 3em; max-width: 1400px; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #d0d7de; padding: 0.3em 0.6em; text-align: right; }
th:first-child, td:first-child, td.text, th[data-type="text"] { text-align: left; }
thead th { background: #f6f8fa; }
table.sortable th { cursor: pointer; user-select: none; }
table.sortable th[aria-sort="ascending"]::after { content: " \\25B2"; }
table.sortable th[aria-sort="descending"]::after { content: " \\25BC"; }
tr.hidden { display: none; }
.plot { width: 100%; max-width: 1100px; height: 460px; }
.filters label { margin-right: 1.2em; }
.note { color: #57606a; font-size: 0.88em; max-width: 1100px; }
dl { display: grid; grid-template-columns: max-content auto; gap: 0.3em 1.2em; }
dt { font-weight: 600; } dd { margin: 0; overflow-wrap: anywhere; }
code, pre { background: #f6f8fa; padding: 0.1em 0.3em; border-radius: 4px; }
pre { padding: 0.6em; overflow-x: auto; }
img.map { max-width: 100%; border: 1px solid #d0d7de; }
"""

# Sorting: a header click sorts the body rows by each cell's data-sort (else its text),
# numerically for data-type="num", and flips the direction on a second click. Filtering:
# a <select data-filter="KEY" data-table="ID"> hides the rows whose data-KEY differs.
JS = """\
"use strict";
(function () {
  function drawFigures() {
    document.querySelectorAll("div.plot[data-figure]").forEach(function (div) {
      var spec = JSON.parse(document.getElementById(div.dataset.figure).textContent);
      Plotly.newPlot(div, spec.data, spec.layout,
                     {displaylogo: false, responsive: true, showSendToCloud: false});
    });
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
