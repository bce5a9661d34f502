"""mkdocs hook: links from a docs page to repository files outside docs/.

The pages link to the committed leaderboards (``../leaderboards/README.md``) with paths that
work on GitHub. mkdocs knows only the files under docs/, so it would call each such link
broken. This hook checks the target exists in the repository instead (a missing one is a
warning, which fails ``mkdocs build --strict``) and points the link at a copy in the built
site, ``_repo/<path>`` (a linked ``index.html`` brings its whole folder, so the leaderboard
website works from the docs site). With ``repo_url`` set in mkdocs.yml, the link goes to
the file on the forge instead and nothing is copied.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
from pathlib import Path

from mkdocs.utils import get_relative_url

# A child of the "mkdocs" logger: its warnings count toward --strict.
log = logging.getLogger("mkdocs.hooks.repo_links")

LINK = re.compile(r"(\]\()([^)\s#]+)([^)\s]*\))")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
COPY_DIR = "_repo"
SCHEME = "offbench-repo:"
PLACEHOLDER = re.compile(r'(href|src)="' + SCHEME + r'([^"]+)"')

_to_copy: set[str] = set()


def _external(target: str) -> bool:
    return target.startswith(("/", "#", "mailto:")) or "://" in target


def _rewrite(match: re.Match, page, config) -> str:
    target = match.group(2)
    if _external(target):
        return match.group(0)
    # normpath, not resolve: a linked folder may be a symlink and still belong to the repository.
    docs_dir = Path(os.path.abspath(config["docs_dir"]))
    root = docs_dir.parent
    path = Path(os.path.normpath(docs_dir / page.file.src_uri / ".." / target))
    if path == docs_dir or docs_dir in path.parents or root not in path.parents:
        return match.group(0)  # a docs file: mkdocs checks it itself
    rel = path.relative_to(root).as_posix()
    if not path.exists():
        log.warning("Doc file '%s' links to '%s', which is not in the repository",
                    page.file.src_uri, target)
        return match.group(0)
    if config.get("repo_url"):
        branch = config["extra"].get("repo_branch", "main")
        url = f"{config['repo_url'].rstrip('/')}/blob/{branch}/{rel}"
    else:
        # A scheme mkdocs leaves alone; on_page_content makes it relative to the page.
        _to_copy.add(rel)
        url = f"{SCHEME}{rel}"
    return f"{match.group(1)}{url}{match.group(3)}"


def on_pre_build(config) -> None:
    _to_copy.clear()  # `mkdocs serve` rebuilds in one process


def on_page_markdown(markdown: str, page, config, files) -> str:
    pieces, last = [], 0
    for fence in FENCE.finditer(markdown):  # code blocks are shown as written
        pieces.append(LINK.sub(lambda m: _rewrite(m, page, config), markdown[last:fence.start()]))
        pieces.append(fence.group(0))
        last = fence.end()
    pieces.append(LINK.sub(lambda m: _rewrite(m, page, config), markdown[last:]))
    return "".join(pieces)


def on_page_content(html: str, page, config, files) -> str:
    return PLACEHOLDER.sub(
        lambda m: f'{m.group(1)}="{get_relative_url(f"{COPY_DIR}/{m.group(2)}", page.url)}"', html)


def on_post_build(config) -> None:
    root = Path(os.path.abspath(config["docs_dir"])).parent
    site = Path(config["site_dir"]) / COPY_DIR
    for rel in sorted(_to_copy):
        source, dest = root / rel, site / rel
        if source.name == "index.html":
            shutil.copytree(source.parent, dest.parent, dirs_exist_ok=True)
        else:
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest)
