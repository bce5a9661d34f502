"""The documentation works as written: runnable snippets run, links resolve, protocol files load,
the README stays a landing page, and the site builds with ``mkdocs build --strict``.

Markers, an HTML comment on the line above a fenced block (docs/development.md lists them):
``<!-- runnable -->`` runs the block (bash or python) in an empty folder with its own
OFFBENCH_HOME, and it must exit 0; ``<!-- runnable slow -->`` does too, as a slow test;
``<!-- file: PATH -->`` writes the block to PATH in that folder first, for every runnable
block of the same page. Every ```toml block with a protocol's keys must load as a protocol.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from offbench.sweep.protocol import load_protocol
from tests._docs import DOCS, README, ROOT, blocks, links, pages

MAX_README_LINES = 200
# Top-level keys only a sweep protocol file has (a pyproject.toml listing has none of them).
PROTOCOL_KEYS = {"algos", "datasets", "seeds", "settings", "runs"}

ALL_BLOCKS = [b for p in pages() for b in blocks(p)]
RUNNABLE = [pytest.param(b, id=b.name, marks=[pytest.mark.slow] if "slow" in b.marker else [])
            for b in ALL_BLOCKS if b.marker.startswith("runnable")]


def _looks_like_protocol(code: str) -> bool:
    try:
        return bool(PROTOCOL_KEYS & set(tomllib.loads(code)))
    except tomllib.TOMLDecodeError:
        return True  # bad TOML: load_protocol names the problem in the test


PROTOCOLS = [pytest.param(b, id=b.name) for b in ALL_BLOCKS
             if b.lang == "toml" and _looks_like_protocol(b.code)]


def _snippet_env(tmp_path: Path) -> dict[str, str]:
    # `offbench` in a snippet is this interpreter's offbench, from this source tree.
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    shim = bin_dir / "offbench"
    # It finds this source tree's offbench whatever PYTHONPATH the snippet sets.
    shim.write_text(f'#!/bin/sh\nPYTHONPATH="{ROOT}${{PYTHONPATH:+:$PYTHONPATH}}" '
                    f'exec "{sys.executable}" -m offbench.cli "$@"\n')
    shim.chmod(0o755)
    path = os.pathsep.join([str(bin_dir), str(Path(sys.executable).parent), os.environ["PATH"]])
    python_path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    return {**os.environ, "PATH": path, "PYTHONPATH": python_path,
            "OFFBENCH_HOME": str(tmp_path / "home"), "COLUMNS": "120"}


def test_some_snippets_are_runnable():
    assert {b.lang for b in ALL_BLOCKS if b.marker.startswith("runnable")} >= {"bash", "python"}


@pytest.mark.parametrize("block", RUNNABLE)
def test_runnable_snippet_exits_0(block, tmp_path):
    assert block.lang in ("bash", "python"), f"{block.name}: runnable {block.lang!r} block"
    command = (["bash", "-euo", "pipefail", "-c", block.code] if block.lang == "bash"
               else [sys.executable, "-c", block.code])
    work = tmp_path / "work"
    work.mkdir()
    for listing in blocks(block.page):  # the page's files (<!-- file: PATH -->) beside it
        if listing.marker.startswith("file:"):
            path = work / listing.marker.removeprefix("file:").strip()
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(listing.code)
    proc = subprocess.run(command, cwd=work, env=_snippet_env(tmp_path), capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, f"{block.name} exited {proc.returncode}:\n{proc.stderr[-3000:]}"


@pytest.mark.parametrize("block", PROTOCOLS)
def test_protocol_shown_in_the_docs_loads(block, tmp_path):
    path = tmp_path / "protocol.toml"
    path.write_text(block.code)
    proto = load_protocol(path)
    assert proto.algos and proto.datasets


def test_the_docs_show_a_protocol_file():
    assert PROTOCOLS


@pytest.mark.parametrize("page", pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_point_to_files(page):
    broken = []
    for target in links(page):
        if "://" in target or target.startswith(("#", "mailto:")):
            continue
        path = target.split("#")[0]
        if path and not (page.parent / path).exists():
            broken.append(target)
    assert not broken, f"{page.relative_to(ROOT)} links to missing files: {broken}"


def test_readme_is_a_landing_page():
    lines = README.read_text("utf-8").splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md has {len(lines)} lines"
    # It links every docs page, so nothing moved out of it is out of reach.
    linked = {Path(t.split("#")[0]).name for t in links(README) if t.startswith("docs/")}
    missing = {p.name for p in DOCS.glob("*.md")} - linked - {"index.md"}
    assert not missing, f"README.md does not link {sorted(missing)}"


def _site_copy(tmp_path: Path) -> Path:
    # The site's inputs: the config and pages copied (so a test may break one), the
    # package (mkdocstrings reads it) and the repository files the pages link to.
    root = tmp_path / "repo"
    root.mkdir()
    shutil.copy(ROOT / "mkdocs.yml", root)
    shutil.copytree(DOCS, root / "docs")
    for name in ("offbench", "leaderboards", "datasets"):
        (root / name).symlink_to(ROOT / name)
    return root


def _mkdocs_build(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run([MKDOCS, "build", "--strict", "--site-dir", str(root / "site")],
                          cwd=root, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})


MKDOCS = shutil.which("mkdocs")
needs_mkdocs = pytest.mark.skipif(MKDOCS is None, reason="mkdocs not installed "
                                  "(pip install -e '.[docs]')")


@pytest.mark.slow  # two builds of the site
@needs_mkdocs
def test_site_builds_strict_and_a_broken_link_fails_it(tmp_path):
    root = _site_copy(tmp_path)
    proc = _mkdocs_build(root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (root / "site" / "_repo" / "leaderboards" / "site" / "index.html").is_file()
    page = root / "docs" / "results.md"
    page.write_text(page.read_text() + "\n[gone](../leaderboards/no-such-table.md)\n")
    proc = _mkdocs_build(root)
    assert proc.returncode != 0
    assert "no-such-table.md" in proc.stderr, proc.stderr[-3000:]
