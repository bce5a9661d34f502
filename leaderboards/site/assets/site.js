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
