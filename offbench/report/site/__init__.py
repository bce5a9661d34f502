"""The leaderboard as a static website: ``<out>/site/``, written by ``offbench leaderboard
build`` beside the Markdown tables, served by ``offbench leaderboard serve``.

Layout (every link relative, so it works from ``file://`` and from any static server
rooted anywhere at or above ``site/``)::

    site/index.html                      cross-dataset summary, aggregate, dataset list
    site/datasets/<stem>.html            one dataset's table, Q error (grid worlds), curves,
                                         P(A beats B), every included run's config
    site/cards/<stem>.html               the card of a standard dataset with no results yet
                                         (with results, the card is on its dataset page)
    site/assets/plotly.min.js  site.js  site.css                the only scripts

Self-contained: no CDN and no network; plotly's offline bundle is copied once, from the
plotly wheel, and every page's figures are inline JSON. Byte for byte a function of the
runs, the tables' JSON documents and the catalog: no timestamps, no random ids, sorted
keys and a fixed order. The whole folder is built beside the old one and swapped in, so
a reader never sees half a site.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from offbench.data import catalog_entries
from offbench.errors import InvalidInputError
from offbench.fs import atomic_write, remove_stale_temps, staging_dir, temp_name
from offbench.report import stats
from offbench.report.leaderboard import DEFAULT_WINDOW, locked, read_docs
from offbench.report.runs_index import RunIndex, scan_runs
from offbench.report.site import assets, cards, dataset_page, index_page, qerror_section
from offbench.report.site.html import page

SITE = "site"  # the folder inside a leaderboard folder


def _pages(index: RunIndex, out: Path, docs: list[dict[str, Any]], entries: dict[str, dict],
           window: int, reps: int, seed: int) -> dict[str, bytes | str]:
    """Every file of the site by its path inside it."""
    files: dict[str, bytes | str] = {
        "assets/plotly.min.js": assets.plotly_bundle().read_bytes(),
        "assets/site.js": assets.JS, "assets/site.css": assets.CSS,
        "index.html": page("offbench leaderboards",
                           index_page.render(docs, entries, reps, seed), "", plots=True),
    }
    boards = {d["dataset"]["dataset_id"] for d in docs}
    for doc in docs:  # a standard dataset's card is a section of its results page
        did = doc["dataset"]["dataset_id"]
        card = cards.build_card(did, entries[did], None, out) if did in entries else None
        body = dataset_page.render(doc, index, card, window, reps, seed,
                                   qerror_section.read_qerror(out, did))
        files[dataset_page.page_name(did)] = page(f"Leaderboard: {did}", body, "../",
                                                  plots=True)
    for did in sorted(set(entries) - boards):  # no results yet: a page of its own
        body = cards.build_card(did, entries[did], None, out)
        files[cards.page_name(did)] = page(f"Dataset: {did}", body, "../", plots=True)
    return files


def _swap_in(staged: Path, site: Path) -> None:
    """Put the staged folder where the site is; the old one is removed after."""
    old = site.parent / temp_name(SITE, "stage")
    if site.exists():
        os.replace(site, old)
    os.replace(staged, site)
    shutil.rmtree(old, ignore_errors=True)


def build_site(
    runs: str | Path,
    out: str | Path,
    *,
    expected_sha: dict[str, str] | None = None,
    lookup: bool = True,
    window: int = DEFAULT_WINDOW,
    reps: int = stats.DEFAULT_REPS,
    seed: int = stats.DEFAULT_SEED,
    cards: list[str] | None = None,
) -> dict[str, Any]:
    """Write ``<out>/site/`` from the tables in ``out`` (built first by
    ``build_leaderboards``) and the runs under ``runs``; ``cards``: the standard ids to
    make a card for (default: the whole catalog). Returns the folder, its files and bytes."""
    out = Path(out)
    docs = sorted(read_docs(out), key=lambda d: d["dataset"]["dataset_id"])
    if not docs:
        raise InvalidInputError(f"no leaderboard tables in {out}: run `offbench leaderboard "
                                "build` on a runs folder with results first")
    index = scan_runs(runs, expected_sha=expected_sha, lookup=lookup)
    catalog = catalog_entries()
    unknown = sorted(set(cards or []) - set(catalog))
    if unknown:
        raise InvalidInputError(f"no standard dataset {unknown[0]} for a card; "
                                "`offbench datasets list` shows the catalog")
    entries = {d: catalog[d] for d in (catalog if cards is None else cards)}
    files = _pages(index, out, docs, entries, window, reps, seed)
    site = out / SITE
    with locked(out):
        remove_stale_temps(out)
        with staging_dir(out, SITE) as staged:
            for rel, data in sorted(files.items()):
                atomic_write(staged / rel, data)
            _swap_in(staged, site)
    size = sum(len(d.encode() if isinstance(d, str) else d) for d in files.values())
    return {"site": str(site), "index": str(site / "index.html"), "files": len(files),
            "bytes": size, "pages": sum(p.endswith(".html") for p in files)}
