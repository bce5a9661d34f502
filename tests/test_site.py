"""The leaderboard website (issue 17): built from a small fixture runs folder, checked as
files (byte-identical rebuilds, relative links only, the tables' numbers) and in a real
headless Chromium driven by Playwright, served by `offbench leaderboard serve`'s server
on 127.0.0.1."""

from __future__ import annotations

import base64
import html
import json
import os
import re
import shutil
import socket
import threading
from pathlib import Path
from urllib.parse import urldefrag, urlparse

import pytest

from offbench.report.leaderboard import build_leaderboards, slug
from offbench.report.site import build_site
from offbench.report.site.assets import plotly_bundle
from offbench.report.site.server import make_server, url_of
from tests._cli import one_line_error, run
from tests._report_fixtures import DS, DS2, EXPECTED_SHA, make_board, make_run

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-background-networking",
                 "--disable-component-update"]
# One classic-control card (histogram) and one grid world (histogram and coverage map).
CARDS = ["offbench/cartpole/random-v0", "offbench/gridworld/narrow-v1"]
REPS = 200


def _build(root: Path) -> Path:
    """The fixture board's tables and site; returns the site folder."""
    runs, out = root / "runs", root / "lb"
    if not runs.exists():
        make_board(runs)
    build_leaderboards(runs, out, expected_sha=EXPECTED_SHA, curves=False, reps=REPS)
    return Path(build_site(runs, out, expected_sha=EXPECTED_SHA, reps=REPS,
                           cards=CARDS)["site"])


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("site"))


def test_rebuild_is_byte_identical_and_the_site_is_self_contained(site, tmp_path):
    shutil.copytree(site.parent.parent / "runs", tmp_path / "runs")
    again = _build(tmp_path)  # another folder, the same runs: the same bytes
    first = _tree(site)
    assert first == _tree(again)
    assert first["assets/plotly.min.js"] == plotly_bundle().read_bytes()
    pages = {k: v.decode() for k, v in first.items() if k.endswith(".html")}
    assert set(pages) == {"index.html", f"datasets/{slug(DS)}.html",
                          f"datasets/{slug(DS2)}.html",
                          *(f"cards/{slug(c)}.html" for c in CARDS)}
    for name, text in pages.items():
        targets = re.findall(r'(?:src|href)="([^"]*)"', text)
        assert targets, name
        for target in targets:  # relative, or the empty icon: nothing leaves the site
            assert (target == "data:," or target.startswith("data:image/png;base64,")
                    or not re.match(r"^([a-z]+:|/)", target)), (name, target)
        plain = re.sub(r"data:image/png;base64,[^\"]+", "", text)
        assert plain.count("plotly.min.js") <= 1 and "cdn" not in plain.lower()
    # each run's config, as parsed, at the end of its dataset's page, where the table links it
    config = json.loads((site.parent.parent / "runs" / slug(DS) / "dql" / "seed3" /
                         "config.json").read_text())
    dataset_page = pages[f"datasets/{slug(DS)}.html"]
    section = dataset_page.split('id="dql-seed3"', 1)[1]
    shown = html.unescape(section.split("<pre>", 1)[1].split("</pre>", 1)[0])
    assert json.loads(shown) == config
    assert 'href="#dql-seed3"' in dataset_page
    for name, text in pages.items():  # every in-page link lands on an element of its page
        for anchor in re.findall(r'href="#([^"]+)"', text):
            assert f'id="{anchor}"' in text, (name, anchor)
    assert not [k for k in first if k.endswith(".png")]  # maps are inline


def _row_cells(text: str, table_id: str) -> list[list[str]]:
    body = text.split(f'<table id="{table_id}"', 1)[1].split("</table>", 1)[0]
    return [[re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", tr)]
            for tr in re.findall(r"<tr[^>]*>(.*?)</tr>", body.split("<tbody>", 1)[1])]


def test_the_pages_show_the_tables_numbers(site):
    """Hand-computed: dql's final normalized scores are 10..50 (IQM of 5 = 0.3 x 20 +
    0.4 x 30 + 0.3 x 40 = 30), diql's 25, 35, 45, 55, 95 (IQM 45); diql beats dql in
    2 + 3 + 4 + 5 + 5 = 19 of the 25 seed pairs."""
    doc = json.loads((site.parent / f"{slug(DS)}.json").read_text())
    page = (site / "datasets" / f"{slug(DS)}.html").read_text()
    rows = {r[0]: r for r in _row_cells(page, "leaderboard")}
    assert rows["dql"][2].startswith("30.0 [") and rows["diql"][2].startswith("45.0 [")
    md = (site.parent / f"{slug(DS)}.md").read_text()
    for algo, cells in rows.items():  # every Markdown column, the same text
        md_row = next(line for line in md.splitlines() if line.startswith(f"| {algo} |"))
        md_cells = [c.strip() for c in md_row.strip("|").split("|")]
        assert cells[:-1] == md_cells[:-1], (cells, md_cells)
    pairs = {r[0]: r[1:] for r in _row_cells(page, f"pairs-{slug(DS)}")}
    order = [r["algo"] for r in doc["rows"]]
    assert order == ["diql", "dql"]
    assert pairs["diql"] == ["-", "0.76"] and pairs["dql"] == ["0.24", "-"]
    index = (site / "index.html").read_text()
    results = _row_cells(index, "results")
    assert sorted((r[0], r[1]) for r in results) == [("diql", DS), ("dql", DS), ("dql", DS2)]
    dql = next(r for r in results if r[:2] == ["dql", DS])
    ci = doc["rows"][1]["final"]["iqm_ci"]
    assert dql[5] == "30.0" and dql[6] == f"[{ci[0]:.1f}, {ci[1]:.1f}]"


def test_cli_build_writes_the_site_unless_told_not_to_and_refuses_an_empty_runs_folder(
        tmp_path):
    runs = tmp_path / "runs"
    for seed in range(2):
        make_run(runs, "dql", seed, [10.0, 20.0 + seed])
    res = run("leaderboard", "build", "--runs", str(runs), "--out", str(tmp_path / "a"),
              "--no-site", "--no-curves")
    assert res.exit_code == 0, res.output
    assert not (tmp_path / "a" / "site").exists()
    res = run("leaderboard", "build", "--runs", str(runs), "--out", str(tmp_path / "b"),
              "--no-curves", "--reps", "100")
    assert res.exit_code == 0, res.output
    assert "site/index.html" in " ".join(res.output.split())
    assert (tmp_path / "b" / "site" / "datasets" / f"{slug(DS)}.html").is_file()
    (tmp_path / "empty").mkdir()
    one_line_error(run("leaderboard", "build", "--runs", str(tmp_path / "empty"), "--out",
                       str(tmp_path / "c")), "no runs under")
    assert not (tmp_path / "c").exists()


def test_serve_refuses_a_busy_port_and_a_missing_site(site, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        one_line_error(run("leaderboard", "serve", "--dir", str(site), "--port", str(port)),
                       f"port {port} on 127.0.0.1 is in use")
    one_line_error(run("leaderboard", "serve", "--dir", str(tmp_path)), "no site at")
    one_line_error(run("leaderboard", "serve", "--dir", str(site), "--port", "70000"),
                   "--port must be from 0 to 65535")


def test_a_failed_rebuild_leaves_the_old_site_whole(site, monkeypatch):
    import offbench.report.site as site_mod
    from offbench.errors import InvalidInputError

    before = _tree(site)
    runs = site.parent.parent / "runs"
    with pytest.raises(InvalidInputError, match="no standard dataset nope/x-v0"):
        build_site(runs, site.parent, expected_sha=EXPECTED_SHA, reps=REPS,
                   cards=["nope/x-v0"])
    written, original = [], site_mod.atomic_write

    def full_disk(path, data):  # the disk fills up half way through the files
        if len(written) == 5:
            raise OSError(28, "No space left on device")
        written.append(path)
        original(path, data)

    monkeypatch.setattr(site_mod, "atomic_write", full_disk)
    with pytest.raises(OSError, match="No space left"):
        build_site(runs, site.parent, expected_sha=EXPECTED_SHA, reps=REPS, cards=CARDS)
    assert len(written) == 5 and _tree(site) == before
    assert [p.name for p in site.parent.iterdir() if p.name.startswith(".site")] == []


def test_cards_say_what_the_catalog_says_and_where_the_data_is_missing(site):
    from offbench.data import catalog_entries
    from offbench.report.site import cards

    entry = catalog_entries()[CARDS[0]]
    page = (site / "cards" / f"{slug(CARDS[0])}.html").read_text()
    info = entry["files"]["data.h5"]
    for text in (entry["command"], f"offbench download {CARDS[0]}", info["sha256"],
                 f"{info['size']} bytes", entry["ref_max_source"]):
        assert html.escape(text, quote=True) in page, text
    histogram = json.loads(re.search(r'id="returns-data">(.*?)</script>', page).group(1))
    assert sum(histogram["data"][0]["y"]) == entry["total_episodes"]  # every episode
    grid = (site / "cards" / f"{slug(CARDS[1])}.html").read_text()
    inline = re.search(r'<img class="map" src="data:image/png;base64,([^"]+)"', grid).group(1)
    assert base64.b64decode(inline).startswith(b"\x89PNG")
    # bytes that are not the catalog's (or no bytes at all), and nothing installed
    moved = {**entry, "files": {"data.h5": {**info, "path": "nowhere/data.h5"}}}
    wrong = {**entry, "files": {"data.h5": {**info, "sha256": "0" * 64}}}
    for bad in (moved, wrong):
        assert cards.load_data(CARDS[0], bad) == (None, "not on this machine")
        body = cards.build_card(CARDS[0], bad, None, site.parent)
        assert "not on this machine: no histogram" in body and 'id="returns"' not in body
        assert "<img" not in body


def test_serve_prints_its_url_and_serves_the_site(site):
    import subprocess
    import sys
    import urllib.request

    proc = subprocess.Popen(
        [sys.executable, "-m", "offbench.cli", "leaderboard", "serve", "--dir",
         str(site.parent), "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env={**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "200"})
    try:
        line = proc.stdout.readline()
        url = re.search(r"http://127\.0\.0\.1:\d+/", line).group(0)
        with urllib.request.urlopen(url + "index.html", timeout=10) as got:
            assert got.status == 200 and b'<table id="results"' in got.read()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


# --- in a real browser ------------------------------------------------------------------

@pytest.fixture(scope="module")
def served(site):
    server = make_server(site, 0, quiet=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield url_of(server)
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


@pytest.fixture(scope="module")
def browser():
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is missing (apt-get install -y chromium)")
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="pip install 'offbench[browser]'")
    with sync_api.sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


class Watched:
    """A page whose console errors, page errors and requests off 127.0.0.1 are kept (the
    latter aborted: a site that reaches out fails here, not silently)."""

    def __init__(self, browser):
        self.context = browser.new_context(viewport={"width": 1280, "height": 900})
        self.errors: list[str] = []
        self.outside: list[str] = []
        self.context.route("**/*", self._route)
        self.page = self.context.new_page()
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))

    def _route(self, route):
        url = urlparse(route.request.url)
        if url.scheme in ("http", "https") and url.hostname != "127.0.0.1":
            self.outside.append(route.request.url)
            route.abort()
        else:
            route.continue_()

    def open(self, url: str):
        response = self.page.goto(url, wait_until="load")
        self.page.wait_for_load_state("networkidle")
        return response

    def close(self):
        self.context.close()


@pytest.fixture
def watched(browser):
    w = Watched(browser)
    yield w
    w.close()


def test_every_page_loads_cleanly_and_every_link_resolves(served, watched):
    todo, seen, checked = [served + "index.html"], set(), 0
    while todo:
        url = todo.pop()
        if url in seen:
            continue
        seen.add(url)
        response = watched.open(url)
        assert response is not None and response.status == 200, url
        links = watched.page.eval_on_selector_all(
            "a[href], link[href], script[src], img[src]",
            "els => els.map(e => e.href || e.src)")
        for link in links:
            link = urldefrag(link)[0]
            if link.startswith("data:"):
                continue
            assert link.startswith(served), f"{url} links outside the site: {link}"
            if link.endswith(".html"):
                todo.append(link)
            elif link not in seen:
                seen.add(link)
                got = watched.context.request.get(link)
                assert got.status == 200, f"{url} links to {link}: HTTP {got.status}"
                checked += 1
    assert watched.errors == [] and watched.outside == []
    pages = [u for u in seen if u.endswith(".html")]
    assert len(pages) == 5 and checked >= 3  # 5 pages; the assets (the map is inline)


def _column(page, table: str, col: int) -> list[str]:
    return page.eval_on_selector_all(
        f"#{table} tbody tr:not(.hidden)",
        f"rows => rows.map(r => r.children[{col}].textContent.trim())")


def test_index_rows_sort_by_a_header_click_and_filter(served, watched):
    watched.open(served + "index.html")
    page = watched.page
    pairs = sorted(zip(_column(page, "results", 0), _column(page, "results", 1), strict=True))
    assert pairs == [("diql", DS), ("dql", DS), ("dql", DS2)]  # a row per algorithm and dataset
    before = [float(v) for v in _column(page, "results", 5)]
    assert before == [45.0, 30.0, -15.0]  # by dataset, best first: not sorted by IQM
    iqm = page.locator("#results thead th", has_text="IQM").first
    iqm.click()
    assert [float(v) for v in _column(page, "results", 5)] == [-15.0, 30.0, 45.0]
    assert _column(page, "results", 1) == [DS2, DS, DS]  # whole rows move, not cells
    iqm.click()  # a second click: descending
    assert [float(v) for v in _column(page, "results", 5)] == [45.0, 30.0, -15.0]
    page.locator("#results thead th", has_text="algorithm").click()
    assert _column(page, "results", 0) == ["diql", "dql", "dql"]
    page.select_option("#filter-quality", "grid")
    assert _column(page, "results", 1) == [DS2]
    page.select_option("#filter-quality", "")
    page.select_option("#filter-env", "CartPole-v1")
    assert len(_column(page, "results", 1)) == 3
    assert watched.errors == [] and watched.outside == []


def test_curves_have_one_trace_per_algorithm_and_a_legend_click_hides_one(served, watched):
    watched.open(served + f"datasets/{slug(DS)}.html")
    page = watched.page
    gd = "document.getElementById('curve-return')"
    legend = page.evaluate(f"{gd}.data.filter(t => t.showlegend !== false).map(t => t.name)")
    assert len(legend) == 2 and all(name.endswith("(n=5)") for name in legend), legend
    groups = page.evaluate(f"[...new Set({gd}.data.map(t => t.legendgroup))].sort()")
    assert groups == ["diql", "dql"]
    drawn = page.locator("#curve-return .scatterlayer .trace").count()
    page.locator("#curve-return .legend .traces .legendtoggle").first.click()
    page.wait_for_function(f"{gd}.data.some(t => t.visible === 'legendonly')")
    hidden = page.evaluate(f"{gd}.data.filter(t => t.visible === 'legendonly')"
                           ".map(t => t.legendgroup)")
    shown = page.evaluate(f"{gd}.data.filter(t => t.visible !== 'legendonly')"
                          ".map(t => t.legendgroup)")
    # the first entry's line, band and dots are hidden; the other algorithm's stay
    assert len(hidden) == 3 and len(set(hidden)) == 1 and set(shown) == set(groups) - set(hidden)
    assert page.locator("#curve-return .scatterlayer .trace").count() < drawn
    assert watched.errors == [] and watched.outside == []


def test_the_site_works_from_file_urls(site, watched):
    watched.open((site / "index.html").as_uri())
    assert len(_column(watched.page, "results", 0)) == 3
    watched.open((site / "datasets" / f"{slug(DS)}.html").as_uri())
    assert watched.page.evaluate("document.getElementById('curve-return').data.length") == 6
    assert watched.errors == [] and watched.outside == []


def test_screenshots_of_the_index_and_a_dataset_page(served, watched, tmp_path_factory,
                                                     capsys):
    folder = Path(os.environ.get("OFFBENCH_SCREENSHOTS") or tmp_path_factory.mktemp("shots"))
    folder.mkdir(parents=True, exist_ok=True)
    shots = {"index.png": "index.html", "dataset.png": f"datasets/{slug(DS)}.html"}
    for name, page in shots.items():
        watched.open(served + page)
        watched.page.screenshot(path=str(folder / name), full_page=True)
        assert (folder / name).stat().st_size > 10_000
    with capsys.disabled():
        print(f"\nsite screenshots: {folder / 'index.png'} {folder / 'dataset.png'}")


def test_a_standard_datasets_card_is_on_its_results_page(tmp_path):
    """With runs on a standard dataset, its card (facts, histogram, the download line) is a
    section of its results page, linked from the index; no separate card page is made."""
    from offbench.data import catalog_entries

    did = CARDS[0]
    entry = catalog_entries()[did]
    sha = entry["files"]["data.h5"]["sha256"]
    runs, out = tmp_path / "runs", tmp_path / "lb"
    for algo in ("dql", "diql"):
        for seed in range(2):
            make_run(runs, algo, seed, [10.0, 20.0 + seed], dataset_id=did, sha=sha)
    build_leaderboards(runs, out, curves=False, reps=REPS)
    site = Path(build_site(runs, out, reps=REPS, cards=CARDS)["site"])
    page = (site / "datasets" / f"{slug(did)}.html").read_text()
    card = page.split('<h2 id="dataset">The dataset</h2>', 1)[1]
    assert html.escape(f"offbench download {did}", quote=True) in card
    assert 'id="returns"' in card and 'href="#dataset"' in page
    assert not (site / "cards" / f"{slug(did)}.html").exists()
    assert (site / "cards" / f"{slug(CARDS[1])}.html").exists()  # no results: its own page
    index = (site / "index.html").read_text()
    assert f'href="datasets/{slug(did)}.html#dataset"' in index
