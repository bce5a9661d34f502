"""The published leaderboard and the folders it is written into, attacked from outside
(issue 30; issue 25 for what a fresh clone serves):

- ``offbench leaderboard serve`` answers only regular files inside its folder (a symlink
  leaving it, a FIFO, a folder without index.html: 404) and only requests whose Host
  header names the address it listens on (421 otherwise: DNS rebinding);
- without --dir it serves ``runs/leaderboard``, else the committed ``leaderboards/site``
  of the checkout, saying so; with neither it names --dir and ``leaderboard build``;
- ``leaderboard build --out`` and the sweep's table step refuse a folder holding files
  offbench did not write, in one line, and leave it byte for byte as it was;
- markup injected into run ids and metadata stays text in a real Chromium page.

A symlink inside the served folder to a file inside it is served (it leaks nothing).
"""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import subprocess
import sys
import threading
from contextlib import contextmanager
from pathlib import Path

import pytest

from offbench.report.folders import MARKER, OWNED
from offbench.report.leaderboard import build_leaderboards
from offbench.report.site import build_site
from offbench.report.site.server import make_server, url_of
from tests._cli import one_line_failure, run, run_subprocess
from tests._report_fixtures import make_run
from tests.test_site import browser, watched  # noqa: F401 - the shared Chromium fixtures

REPO = Path(__file__).resolve().parents[2]
SECRET = "TOPSECRET-do-not-serve"
SERVE_ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "300"}


# --- a real `serve` process and a real HTTP client ----------------------------------------

@contextmanager
def _serve(*args: str, cwd: Path | None = None, env: dict | None = None):
    """`offbench leaderboard serve --port 0 ARGS` as a process; yields (port, lines it
    printed up to and including its `serving ... at URL` line)."""
    proc = subprocess.Popen([sys.executable, "-m", "offbench.cli", "leaderboard", "serve",
                             "--port", "0", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=cwd, env=env or SERVE_ENV)
    try:
        lines: list[str] = []
        while not lines or not lines[-1].startswith("serving"):
            line = proc.stdout.readline()
            assert line, "serve exited early: " + "".join(lines)
            lines.append(line)
        port = int(re.search(r"http://127\.0\.0\.1:(\d+)/", lines[-1]).group(1))
        yield port, lines
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _get(port: int, path: str, host: str | None = "", method: str = "GET") -> tuple[int, str]:
    """One request with the Host header given (default: 127.0.0.1:port; None: none)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        if host is not None:
            conn.putheader("Host", host or f"127.0.0.1:{port}")
        conn.endheaders()
        resp = conn.getresponse()
        return resp.status, resp.read().decode(errors="replace")
    finally:
        conn.close()


@pytest.fixture(scope="module")
def hostile_site(tmp_path_factory):
    """A served folder full of ways out of it, beside the secrets they point at."""
    root = tmp_path_factory.mktemp("hostile")
    (root / "secret.txt").write_text(SECRET)
    (root / "outside").mkdir()
    (root / "outside" / "index.html").write_text(SECRET)
    site = root / "site"
    (site / "sub").mkdir(parents=True)
    (site / "index.html").write_text("<p>home page</p>")
    (site / "page.html").write_text("<p>a page</p>")
    (site / "sub" / "a.txt").write_text("in a folder without index.html")
    (site / "alias.html").symlink_to("page.html")  # inside to inside: served
    (site / "leak.txt").symlink_to(root / "secret.txt")
    (site / "relative-leak.txt").symlink_to("../secret.txt")
    (site / "passwd").symlink_to("/etc/passwd")
    (site / "outdir").symlink_to(root / "outside", target_is_directory=True)
    os.mkfifo(site / "fifo")
    with _serve("--dir", str(site)) as (port, _):
        yield port


def test_serve_answers_its_own_host_and_refuses_any_other(hostile_site):
    port = hostile_site
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}"):
        status, body = _get(port, "/index.html", host)
        assert status == 200 and "home page" in body, host
    assert _get(port, "/")[0] == 200
    for host in (f"evil.example:{port}", "evil.example", f"127.0.0.1:{port + 1}", " ",
                 f"127.0.0.1.evil.example:{port}", None):  # " ": empty; None: no header
        status, body = _get(port, "/index.html", host)
        assert status == 421 and "home page" not in body, host
    assert _get(port, "/index.html", f"evil.example:{port}", method="HEAD")[0] == 421


@pytest.mark.parametrize("path", [
    "/leak.txt", "/relative-leak.txt", "/passwd", "/outdir/", "/outdir/index.html",
    "/outdir", "/fifo", "/sub/", "/sub", "/../secret.txt", "/%2e%2e/secret.txt",
    "/..%2fsecret.txt", "/%2e%2e%2fsecret.txt", "/sub/..%2f..%2fsecret.txt",
    "/%c0%ae%c0%ae/secret.txt", "//etc/passwd", "/nothing-here.html",
])
def test_serve_never_answers_with_anything_outside_its_folder(hostile_site, path):
    status, body = _get(hostile_site, path)
    assert status in (400, 403, 404), (path, status)
    assert SECRET not in body and "root:" not in body and "a.txt" not in body, path


def test_serve_follows_a_symlink_that_stays_inside(hostile_site):
    assert _get(hostile_site, "/alias.html") == (200, "<p>a page</p>")
    assert _get(hostile_site, "/leak.txt", method="HEAD")[0] == 404


# --- what `serve` shows without --dir (issue 25) ------------------------------------------

def _board_folder(root: Path, text: str) -> Path:
    (root / "site").mkdir(parents=True)
    (root / "site" / "index.html").write_text(text)
    return root


def test_serve_without_dir_serves_the_local_board_else_the_committed_one(tmp_path):
    committed = _board_folder(tmp_path / "leaderboards", "committed copy")
    (committed / MARKER).write_text("# Committed leaderboard\n")
    with _serve(cwd=tmp_path) as (port, lines):
        assert lines[0].strip() == ("no local leaderboard at runs/leaderboard; serving the "
                                    "committed one at leaderboards/site")
        assert _get(port, "/") == (200, "committed copy")
    _board_folder(tmp_path / "runs" / "leaderboard", "my own board")
    with _serve(cwd=tmp_path) as (port, lines):
        assert len(lines) == 1 and _get(port, "/") == (200, "my own board")
    if (REPO / "leaderboards" / MARKER).is_file():  # elsewhere: this checkout's own board
        (tmp_path / "elsewhere").mkdir()
        with _serve(cwd=tmp_path / "elsewhere") as (port, lines):
            assert str(REPO / "leaderboards" / "site") in lines[0]
            status, body = _get(port, "/index.html")
            assert status == 200 and body == (REPO / "leaderboards/site/index.html").read_text()


def test_serve_with_nothing_to_serve_names_dir_and_build(tmp_path):
    """An install without the checkout (the package copied alone), run from an empty
    folder: one line, exit 2."""
    shutil.copytree(REPO / "offbench", tmp_path / "pkg" / "offbench",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "empty").mkdir()
    proc = run_subprocess("leaderboard", "serve", "--port", "0", cwd=tmp_path / "empty",
                          env={"PYTHONPATH": str(tmp_path / "pkg"), "COLUMNS": "300"})
    one_line_failure(proc, "no local leaderboard at runs/leaderboard and no committed one")
    assert "--dir" in proc.stderr + proc.stdout
    assert "`offbench leaderboard build`" in proc.stderr + proc.stdout


# --- folders the user owns ----------------------------------------------------------------

def _snapshot(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder``: a file's bytes, None for a folder."""
    return {p.relative_to(folder).as_posix(): None if p.is_dir() else p.read_bytes()
            for p in sorted(folder.rglob("*"))}


def _users_folder(folder: Path) -> Path:
    (folder / "site" / "drafts").mkdir(parents=True)
    (folder / "README.md").write_text("# my project notes\n")
    (folder / "site" / "index.html").write_text("<p>my own site</p>")
    return folder


def _runs(root: Path) -> Path:
    for seed in range(2):
        make_run(root, "dql", seed, [10.0, 20.0 + seed])
    return root


def test_leaderboard_build_into_a_users_folder_refuses_and_changes_nothing(tmp_path):
    runs, mine = _runs(tmp_path / "runs"), _users_folder(tmp_path / "mine")
    before = _snapshot(mine)
    proc = run_subprocess("leaderboard", "build", "--runs", runs, "--out", mine, "--reps",
                          "100", env={"COLUMNS": "300"})
    one_line_failure(proc, f"--out {mine} holds files offbench did not write (README.md, site)")
    assert "empty or new folder" in proc.stderr + proc.stdout
    assert _snapshot(mine) == before


def test_leaderboard_build_writes_where_offbench_may(tmp_path):
    """A missing or empty folder (then marked), its own marked one, the committed one
    (COMMITTED.md, from before the marker), and one holding only the runs it reads."""
    runs = _runs(tmp_path / "runs")
    committed = tmp_path / "committed"
    committed.mkdir()
    (committed / MARKER).write_text("# Committed leaderboard\n")
    (committed / "README.md").write_text("old tables\n")
    (tmp_path / "empty").mkdir()
    _runs(tmp_path / "both" / "runs")
    for out, rs in ((tmp_path / "new", runs), (tmp_path / "new", runs),
                    (tmp_path / "empty", runs), (committed, runs),
                    (tmp_path / "both", tmp_path / "both" / "runs")):
        res = run("leaderboard", "build", "--runs", str(rs), "--out", str(out),
                  "--no-curves", "--no-site", "--reps", "100")
        assert res.exit_code == 0, res.output
        assert (out / "README.md").read_text() != "old tables\n"
        # the committed folder keeps its own marker only (no new file in the checkout)
        assert (out / OWNED).is_file() != (out == committed)


TABLES_PROTOCOL = """\
runs = "runs"
tables = "."
algos = ["dql"]
datasets = ["offbench/cartpole/dqlrnd-v0"]
seeds = "0"

[settings]
num_updates = 200
eval_every = 100
eval_episodes = 2
"""


@pytest.mark.slow
def test_sweep_table_step_into_a_users_folder_refuses_before_any_cell(tmp_path):
    mine = _users_folder(tmp_path / "mine")
    (mine / "protocol.toml").write_text(TABLES_PROTOCOL)
    before = _snapshot(mine)
    for extra in ([], ["--dry-run"]):
        proc = run_subprocess("sweep", "--protocol", mine / "protocol.toml", "--quiet", *extra,
                              env={"COLUMNS": "300"})
        one_line_failure(proc, f"{mine} holds files offbench did not write (README.md, site)")
        assert _snapshot(mine) == before  # no runs/, no marker, the user's files untouched
    # the protocol file and its runs folder alone are no reason to refuse
    ours = tmp_path / "ours"
    (ours / "runs").mkdir(parents=True)
    (ours / "protocol.toml").write_text(TABLES_PROTOCOL)
    res = run("sweep", "--protocol", str(ours / "protocol.toml"), "--dry-run")
    assert res.exit_code == 0, res.output


# --- injected markup in a real browser ----------------------------------------------------

ALGO = "mypkg.mod:<img src=x onerror=window.__pwned=1>"  # a plug-in's label
DATASET = 'lab/x"><svg onload=window.__pwned=2>-v0'
INJECTED = {
    "env_id": "<img src=y onerror=window.__pwned=3>",
    "ref_min_source": '"><script>window.__pwned=4</script>',
    "git_commit": "</dd><script>window.__pwned=5</script>",
}


def _hostile_runs(runs: Path) -> None:
    """Runs whose algorithm, dataset id, dataset metadata and config carry markup."""
    for did in ("test/synth/cart-v0", DATASET):
        for algo, seed in ((ALGO, 0), (ALGO, 1), ("dql", 0), ("dql", 1)):
            d = make_run(runs, algo, seed, [10.0, 20.0 + seed], dataset_id=did)
            cfg = json.loads((d / "config.json").read_text())
            cfg["dataset"]["env_id"] = INJECTED["env_id"]
            cfg["dataset"]["ref_min_source"] = INJECTED["ref_min_source"]
            cfg["git_commit"] = INJECTED["git_commit"]
            cfg["config"]["hidden"] = '"><script>window.__pwned=6</script>'
            (d / "config.json").write_text(json.dumps(cfg))


@contextmanager
def _served(site: Path):
    server = make_server(site, 0, quiet=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield url_of(server)
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


INERT = """() => ({
  pwned: typeof window.__pwned,
  elements: document.querySelectorAll('img[src="x"], img[src="y"], svg[onload], [onerror]').length,
  scripts: [...document.scripts].filter(s => s.type !== "application/json"
                                          && s.text.includes("__pwned")).length,
  text: document.body.innerText,
})"""


def _inert(watched, page_url: str) -> str:  # noqa: F811
    """Nothing injected ran or became an element on the page at ``page_url``, after a
    header click (the JS sorts rows) and, on the index, the injected filter value; returns
    the page's text."""
    assert watched.open(page_url).status == 200, page_url
    watched.page.locator("table th").first.click()
    env = watched.page.locator('select[data-filter="env"]')
    if env.count():  # the filter whose option value is the injected env id
        env.first.select_option(value=INJECTED["env_id"])
    got = watched.page.evaluate(INERT)
    assert got["pwned"] == "undefined" and got["elements"] == 0 and got["scripts"] == 0, (
        page_url, got)
    return got["text"]


def test_injected_markup_in_ids_and_metadata_stays_text_in_chromium(tmp_path, watched):  # noqa: F811
    runs, out = tmp_path / "runs", tmp_path / "lb"
    _hostile_runs(runs)
    build_leaderboards(runs, out, curves=False, reps=100, lookup=False)
    site = Path(build_site(runs, out, reps=100, cards=[], lookup=False)["site"])
    watched.page.set_default_timeout(180_000)  # plotly's 4 MB on a loaded CI machine
    with _served(site) as url:
        shown = _inert(watched, url + "index.html")
        pages = sorted(set(watched.page.eval_on_selector_all(
            'a[href^="datasets/"]', "els => els.map(e => e.href)")))
        for page_url in pages:
            shown += _inert(watched, page_url)
    # runs whose ids carry markup are excluded by the strict reader (not an algorithm
    # name, not a dataset id); the page names them by folder, as text
    assert len(pages) == 1 and watched.errors == [] and watched.outside == []
    for text in (ALGO.replace(":", "."), *INJECTED.values()):
        assert text in shown, text  # shown literally, not dropped
