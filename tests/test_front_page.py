"""The site's front page for a researcher (issue 25): the datasets x algorithms matrix
against the tables' JSON, the best per row, performance profiles and the probability of
improvement (hand-computed), one colour per algorithm on every page, the Q-error tables on
a grid world's page, and no element past the viewport at 400 and 1400 px (index, dataset
pages, a grid world's card), all in a real headless Chromium on a site built from small
synthetic runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from offbench.report import overview, stats
from offbench.report.leaderboard import build_leaderboards, slug
from offbench.report.palette import BUILTIN_COLORS, algo_color
from offbench.report.site import build_site
from offbench.report.site.qerror_section import read_qerror
from tests._report_fixtures import make_run
from tests.test_site import browser  # noqa: F401 - the shared Chromium fixture

REPS = 200
NEW = "mynew"  # a method the registry does not know: ordered after the built-ins
GRID = "test/gridworld/partial-v0"
CARD = "offbench/gridworld/narrow-v1"  # a grid world's card: its command box and map
# Final normalized score per seed (make_run's reference scores: normalized = return / 2).
FINALS = {
    "test/beta/random-v0": {"dql": [10, 20, 30], "cql": [40, 50, 60], "diql": [5, 6, 7]},
    # IQMs 20.0 and 20.03: tied as printed, both marked
    "test/beta/medium-v0": {"dql": [10, 20, 30], "cql": [10, 20, 30.2], "diql": [1, 1, 1]},
    "test/alpha/expert-v0": {"dql": [90, 95, 100], "cql": [70, 80, 90],
                             "diql": [60, 98, 99], NEW: [10, 10, 10]},
    "test/alpha/random-v0": {"dql": [1, 2, 3], "cql": [1, 2, 3], "diql": [0, 0, 0]},  # a tie
    GRID: {"dql": [20, 30, 40], "diql": [50, 60, 70], NEW: [80, 80, 81]},
}
ORDER = ["dql", "cql", "diql", NEW]  # the registry's order, then the others by name


def qerror_doc() -> dict:
    """A Q-error document as `offbench qerror` writes it, two algorithms."""
    def metric(mean, std):
        return {"mean": mean, "std": std, "per_seed": [mean]}

    rows = []
    for algo, total in (("dql", 12.5), ("diql", 3.25)):
        row = {"algo": algo, "seeds": [0, 1, 2], "num_updates": [300],
               "reaches_goal": 2, "greedy_outcome": ["goal", "goal", "wall"],
               "greedy_return": [-16.0, -16.0, -100.0]}
        for key in ("total", "total_in", "total_out", "over", "over_in", "over_out"):
            row[key] = row[f"bc_{key}"] = metric(total, 0.5)
        row["total_out"] = row["bc_total_out"] = {"mean": None, "std": None, "per_seed": []}
        rows.append(row)
    return {"kind": "offbench-qerror/2", "dataset": {"id": GRID, "sha256": "a" * 64},
            "rows": rows}


@pytest.fixture(scope="module")
def board(tmp_path_factory) -> Path:
    """The tables and the site; returns the tables' folder (the site is ``site/`` in it)."""
    root = tmp_path_factory.mktemp("front")
    runs, out = root / "runs", root / "lb"
    for did, per_algo in FINALS.items():
        for algo, finals in per_algo.items():
            for seed, final in enumerate(finals):
                make_run(runs, algo, seed, [0.0, 2.0 * final], dataset_id=did)
    build_leaderboards(runs, out, curves=False, reps=REPS, lookup=False)
    (out / f"{slug(GRID)}-qerror.json").write_text(json.dumps(qerror_doc()))
    build_site(runs, out, reps=REPS, cards=[CARD], lookup=False)
    return out


def _docs(board: Path) -> dict[str, dict]:
    return {did: json.loads((board / f"{slug(did)}.json").read_text()) for did in FINALS}


# --- the statistics, against hand-computed values ----------------------------------------

def test_performance_profile_and_its_band_by_hand():
    # runs 0, 10, 20, 30: above -1 all four, above 0 three, above 15 two, above 30 none
    got = stats.performance_profile([[0.0, 10.0], [20.0, 30.0]], [-1.0, 0.0, 15.0, 30.0])
    assert got.tolist() == [1.0, 0.75, 0.5, 0.0]
    # one seed per task: every resample is the data itself, so the band is the profile
    lo, hi = stats.profile_band([[0.0], [10.0], [20.0], [30.0]], [-1.0, 0.0, 15.0, 30.0],
                                reps=100)
    assert lo.tolist() == hi.tolist() == [1.0, 0.75, 0.5, 0.0]
    lo, hi = stats.profile_band([[0.0, 10.0, 20.0]], [5.0], reps=500)
    assert 0.0 <= lo[0] < 2 / 3 < hi[0] <= 1.0  # an interval around 2 of 3 runs


def test_probability_of_improvement_across_tasks_by_hand():
    # task 1: every a beats every b (1.0); task 2: a=1 ties b=1 (1/2), loses to b=2 (0)
    pairs = [([3.0, 4.0], [1.0, 2.0]), ([1.0], [1.0, 2.0])]
    assert stats.average_probability_of_improvement(pairs) == pytest.approx(0.625)
    # resamples of task 1 always give 1.0 and of [1] vs [1] always 1/2: a point interval
    assert stats.improvement_ci([([3.0, 4.0], [1.0, 2.0]), ([1.0], [1.0])], reps=300) == (
        0.75, 0.75)
    lo, hi = stats.improvement_ci(pairs, reps=2000, seed=3)
    assert lo < 0.625 < hi and (lo, hi) == stats.improvement_ci(pairs, reps=2000, seed=3)
    with pytest.raises(ValueError):
        stats.improvement_ci([], reps=100)


def test_overview_numbers_come_from_the_tables(board):
    docs = list(_docs(board).values())
    assert overview.board_algos(docs) == ORDER
    prof = overview.profiles(docs, REPS, 0)
    new = prof["algos"][NEW]
    assert (new["datasets"], new["runs"]) == (2, 6) and prof["algos"]["cql"]["runs"] == 12
    taus = np.asarray(prof["taus"])
    assert taus[0] == 0.0 and taus[-1] == 100.0  # the lowest score to the highest
    i = int(np.argmin(abs(taus - 50.0)))  # NEW's runs 10, 10, 10, 80, 80, 81: 3 of 6 > 50
    assert new["fraction"][i] == 0.5
    imp = overview.improvement(docs, REPS, 0)
    assert imp["reference"] == "diql"
    rows = {r["algo"]: r for r in imp["rows"]}
    assert list(rows) == ["dql", "cql", NEW]
    # diql vs NEW: on expert diql wins 9 of the 9 seed pairs, on the grid world 0 of 9
    assert rows[NEW]["p"] == 0.5 and rows[NEW]["datasets"] == 2
    # diql vs cql: alpha/expert (60, 98, 99 vs 70, 80, 90) 6 of 9, the other three 0
    assert rows["cql"]["p"] == pytest.approx(round((0 + 6 / 9 + 0 + 0) / 4, 4))
    assert rows["cql"]["ci"][0] <= rows["cql"]["p"] <= rows["cql"]["ci"][1]


def test_one_colour_per_algorithm_fixed_for_the_builtins_and_stable_for_others():
    assert algo_color("diql") == BUILTIN_COLORS["diql"]
    assert algo_color(NEW) == algo_color(NEW) and algo_color(NEW) not in BUILTIN_COLORS.values()
    assert re.fullmatch(r"#[0-9a-f]{6}", algo_color("some/other:Method"))


# --- in Chromium -------------------------------------------------------------------------

def _opener(browser):  # noqa: F811
    """(open(url, width) -> a Playwright page, its figures drawn; errors kept, contexts)."""
    contexts, errors = [], []

    def opener(url: str, width: int = 1280):
        context = browser.new_context(viewport={"width": width, "height": 900})
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", lambda m: m.type == "error" and errors.append(m.text))
        page.set_default_timeout(120_000)  # plotly's bundle on a loaded machine
        page.goto(url, wait_until="load")
        page.wait_for_function("[...document.querySelectorAll('div.plot')].every("
                               "d => d.querySelector('.main-svg'))")
        return page

    opener.errors = errors
    return opener, contexts


@pytest.fixture
def open_page(browser):  # noqa: F811
    opener, contexts = _opener(browser)
    yield opener
    for context in contexts:
        context.close()


@pytest.fixture(scope="module")
def index(browser, board):  # noqa: F811
    """The front page, loaded once for the tests that only read it (plotly's bundle takes
    seconds to parse on a loaded machine)."""
    opener, contexts = _opener(browser)
    page = opener((board / "site" / "index.html").as_uri())
    yield page
    assert opener.errors == []
    for context in contexts:
        context.close()


MATRIX_CELLS = """() => [...document.querySelectorAll('#matrix-table tr[data-dataset]')].map(tr => ({
  dataset: tr.dataset.dataset, level: tr.querySelector('th').textContent.trim(),
  cells: [...tr.querySelectorAll('td')].map(td => ({
    algo: td.dataset.algo, value: (td.querySelector('.v') || td).textContent.trim(),
    ci: td.querySelector('.ci') ? td.querySelector('.ci').textContent.trim() : null,
    best: td.classList.contains('best'), star: !!td.querySelector('.star'),
    said: td.textContent.includes('(best)'), bold: getComputedStyle(td).fontWeight,
    href: td.querySelector('a') ? td.querySelector('a').getAttribute('href') : null}))}))"""


def test_the_matrix_cells_match_the_json_and_rows_are_grouped(board, index):
    page = index
    heads = page.eval_on_selector_all("#matrix-table thead th[data-algo]",
                                      "els => els.map(e => e.dataset.algo)")
    assert heads == ORDER
    rows = page.evaluate(MATRIX_CELLS)
    # environments sorted; within one, levels in the standard order (random before expert)
    assert [r["dataset"] for r in rows] == ["test/alpha/random-v0", "test/alpha/expert-v0",
                                            "test/beta/random-v0", "test/beta/medium-v0", GRID]
    groups = page.eval_on_selector_all("#matrix-table tr.group th",
                                       "els => els.map(e => e.textContent)")
    assert groups == ["test/alpha", "test/beta", "test/gridworld"]
    docs = _docs(board)
    for row in rows:
        by_algo = {r["algo"]: r["final"] for r in docs[row["dataset"]]["rows"]}
        assert [c["algo"] for c in row["cells"]] == ORDER
        for c in row["cells"]:
            final = by_algo.get(c["algo"])
            if final is None:
                assert c["value"] == "-" and c["href"] is None
                continue
            lo, hi = final["iqm_ci"]
            assert c["value"] == f"{final['iqm']:.1f}", (row["dataset"], c)
            assert c["ci"] == f"[{lo:.1f}, {hi:.1f}]"
            assert c["href"] == f"datasets/{slug(row['dataset'])}.html"


def test_the_best_of_each_row_is_marked_and_is_the_max(board, index):
    page = index
    docs = _docs(board)
    marked = {}
    for row in page.evaluate(MATRIX_CELLS):
        iqms = {r["algo"]: r["final"]["iqm"] for r in docs[row["dataset"]]["rows"]}
        top = f"{max(iqms.values()):.1f}"
        for c in row["cells"]:
            if c["algo"] not in iqms:
                assert not c["best"]
                continue
            is_top = f"{iqms[c['algo']]:.1f}" == top
            assert c["best"] == c["star"] == c["said"] == is_top, (row["dataset"], c)
            assert (int(c["bold"]) >= 700) == is_top
        marked[row["dataset"]] = [c["algo"] for c in row["cells"] if c["best"]]
    # IQM of 3 seeds = x1/6 + 2 x2/3 + x3/6: on expert dql 95, diql 91.8, cql 80; on the
    # grid world NEW 80.2; on alpha/random dql and cql tie at 2.0, both marked
    assert marked == {"test/alpha/random-v0": ["dql", "cql"], "test/alpha/expert-v0": ["dql"],
                      "test/beta/random-v0": ["cql"], "test/beta/medium-v0": ["dql", "cql"],
                      GRID: [NEW]}


def test_levels_in_the_fixed_order_and_all_rows_kept(board, index):
    page = index
    first = "els => els.map(e => e.children[0].textContent.trim())"
    assert page.eval_on_selector_all("#levels tbody tr", first) == ORDER
    assert page.eval_on_selector_all("#aggregate tbody tr", first) == ORDER
    results = page.eval_on_selector_all("#results tbody tr", "els => els.length")
    assert results == sum(len(v) for v in FINALS.values())
    assert page.locator("#all-rows").count() == 1
    assert page.locator('nav.sections a[href="#all-rows"]').count() == 1
    title = page.evaluate("document.getElementById('profile-plot').layout.title.text")
    assert "normalized score" in title and "runs per algorithm" in title
    assert "mynew: 2 datasets x 3 seeds = 6 runs" in page.locator("#profiles + p").inner_text()
    imp = page.evaluate("document.getElementById('improvement-plot').layout.title.text")
    assert "P(diql &gt; X)" in imp or "P(diql > X)" in imp


def _trace_colours(page, div: str) -> dict[str, set[str]]:
    """Per legend group (an algorithm) the line colours of a figure's traces."""
    return page.evaluate(f"""() => {{
      const out = {{}};
      for (const t of document.getElementById('{div}').data) {{
        (out[t.legendgroup] = out[t.legendgroup] || []).push(
          (t.line && t.line.color) || t.marker.color); }}
      return out; }}""")


def _bar_colours(page, div: str, axis: str) -> dict[str, str]:
    return page.evaluate(f"""() => {{ const t = document.getElementById('{div}').data[0];
      return Object.fromEntries(t.{axis}.map((a, i) => [a, t.marker.color[i]])); }}""")


def test_one_colour_per_algorithm_on_every_page_and_plot(board, index, open_page):
    page = index
    legend = dict(page.eval_on_selector_all(
        "ul.legend li", "els => els.map(e => [e.dataset.algo, "
                        "getComputedStyle(e.querySelector('.swatch')).backgroundColor])"))
    assert list(legend) == ORDER and len(set(legend.values())) == len(ORDER)
    hexes = {a: algo_color(a) for a in ORDER}
    for algo, rgb in legend.items():  # the swatch drawn is the palette's colour
        r, g, b = (int(hexes[algo][i:i + 2], 16) for i in (1, 3, 5))
        assert rgb == f"rgb({r}, {g}, {b})", (algo, rgb)
    seen = [{a: set(c) for a, c in _trace_colours(page, "profile-plot").items()},
            {a: {c} for a, c in _bar_colours(page, "aggregate-plot", "x").items()},
            {a: {c} for a, c in _bar_colours(page, "improvement-plot", "y").items()}]
    for did in (GRID, "test/alpha/expert-v0"):
        page = open_page((board / "site" / "datasets" / f"{slug(did)}.html").as_uri())
        seen.append({a: set(c) for a, c in _trace_colours(page, "curve-return").items()})
    for figure in seen:
        assert figure and all(c == {hexes[a]} for a, c in figure.items()), figure
    assert open_page.errors == []


OVERFLOW = """() => {
  const w = window.innerWidth, bad = [];
  const scroller = el => { for (let p = el.parentElement; p && p !== document.body;
                                p = p.parentElement) {
      if (['auto', 'scroll', 'hidden'].includes(getComputedStyle(p).overflowX)) return p; }
    return null; };
  for (const el of document.querySelectorAll('body *')) {
    const r = el.getBoundingClientRect();
    if ((r.width === 0 && r.height === 0) || r.right <= w + 1) continue;
    const box = scroller(el);
    if (box && box.getBoundingClientRect().right <= w + 1) continue;
    bad.push(`${el.tagName}.${el.className} right=${Math.round(r.right)}`);
  }
  return {scroll: document.documentElement.scrollWidth, width: w, bad: bad.slice(0, 10)};
}"""


@pytest.mark.parametrize("width", [400, 1400])
@pytest.mark.slow
def test_nothing_overflows_the_viewport(board, open_page, width):
    site = board / "site"
    pages = ["index.html", f"datasets/{slug('test/alpha/expert-v0')}.html",
             f"datasets/{slug(GRID)}.html", f"cards/{slug(CARD)}.html"]
    for name in pages:
        page = open_page((site / name).as_uri(), width)
        got = page.evaluate(OVERFLOW)
        assert got["scroll"] <= got["width"] == width and got["bad"] == [], (name, got)
        # plots fit and their legends are not clipped: inside the plot's own box
        for box in page.eval_on_selector_all(
                "div.plot, div.plot .legend", "els => els.map(e => e.getBoundingClientRect()"
                ".right)"):
            assert box <= width + 1, (name, box)
    assert open_page.errors == []


def test_the_grid_world_page_shows_its_q_error_tables(board, open_page):
    assert read_qerror(board, "test/alpha/expert-v0") is None
    page = open_page((board / "site" / "datasets" / f"{slug(GRID)}.html").as_uri())
    rows = page.eval_on_selector_all(
        "#qerror-star tbody tr", "els => els.map(e => [...e.children].map(c => c.textContent))")
    # algorithm, seeds, updates, total, total in, total out (none: n/a), over, ...
    assert rows == [["dql", "3", "300", "12.50 ± 0.50", "12.50 ± 0.50", "n/a",
                     "12.50 ± 0.50", "12.50 ± 0.50", "12.50 ± 0.50"],
                    ["diql", "3", "300", "3.25 ± 0.50", "3.25 ± 0.50", "n/a",
                     "3.25 ± 0.50", "3.25 ± 0.50", "3.25 ± 0.50"]]
    assert page.locator("#qerror-bc tbody tr").count() == 2
    greedy = page.eval_on_selector_all("#qerror-greedy tbody tr td:nth-child(2)",
                                       "els => els.map(e => e.textContent)")
    assert greedy == ["2/3", "2/3"]
    other = page.context.new_page()
    other.goto((board / "site" / "datasets" / f"{slug('test/alpha/expert-v0')}.html").as_uri())
    assert other.locator("#qerror").count() == 0


def test_the_curve_pngs_draw_each_algorithm_in_its_site_colour(tmp_path):
    """A board of cql and diql alone: drawn by position, they were blue and red; by the
    palette, cql is red and diql orange, as on every other board and page."""
    import io

    import matplotlib.image

    from offbench.report.curves import plot_dataset
    from offbench.report.runs_index import scan_runs

    for algo, finals in (("cql", [40, 50]), ("diql", [60, 70])):
        for seed, final in enumerate(finals):
            make_run(tmp_path, algo, seed, [0.0, final, 2.0 * final])
    png = plot_dataset(scan_runs(tmp_path, lookup=False), "test/synth/cart-v0")
    pixels = matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]
    drawn = {tuple(p) for p in np.round(pixels.reshape(-1, 3) * 255).astype(int).tolist()}

    def rgb(hex_colour: str) -> tuple[int, ...]:
        return tuple(int(hex_colour[i:i + 2], 16) for i in (1, 3, 5))

    assert rgb(algo_color("diql")) in drawn and rgb(algo_color("cql")) in drawn
    assert rgb(algo_color("dql")) not in drawn  # the first colour, had it gone by position
