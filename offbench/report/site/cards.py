"""Dataset cards: one page per standard dataset, from the catalog, its manifest and, when
the bytes are here (the bundled mirror, else the local store), the data itself.

A card says what the dataset is (env and spaces, steps and episodes, the histogram of
its episode returns), where its reference scores come from, how to check it (sha256,
size), how it was made (the exact ``offbench collect`` command) and how to get it
(``offbench download``); a grid world's card adds its coverage map
(``gridmaps.coverage_png``, the picture ``offbench qerror`` draws). Data that is not
here is said, never guessed: the card then has no histogram.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import numpy as np

from offbench.data import catalog, measures
from offbench.data.local import load_local as load_data
from offbench.report import gridmaps
from offbench.report.leaderboard import COVERAGE_SUFFIX, quality
from offbench.report.qerror import dataset_refs
from offbench.report.runs_index import dataset_folder
from offbench.report.site.html import code, dl, esc, figure, layout_of, rounded

HIST_BINS = 40
GAMMA = 0.99  # the coverage map does not depend on it; the exact references need one


def page_name(dataset_id: str) -> str:
    return f"cards/{dataset_folder(dataset_id)}.html"


def return_histogram(returns: np.ndarray, dataset_id: str):
    """Episode returns as a bar chart of fixed bins (computed here: a page of 10,000 raw
    returns would weigh more than the picture)."""
    lo, hi = float(returns.min()), float(returns.max())
    if lo == hi:
        lo, hi = lo - 0.5, hi + 0.5
    counts, edges = np.histogram(returns, bins=HIST_BINS, range=(lo, hi))
    mids = (edges[:-1] + edges[1:]) / 2
    bars = {"type": "bar", "x": rounded(mids), "y": [int(c) for c in counts],
            "width": round(float(edges[1] - edges[0]), 6), "name": "episodes",
            "customdata": [[a, b] for a, b in zip(rounded(edges[:-1]), rounded(edges[1:]),
                                                  strict=True)],
            "marker": {"color": "#1f77b4"},
            "hovertemplate": "return [%{customdata[0]:.2f}, %{customdata[1]:.2f}): "
                             "%{y} episodes<extra></extra>"}
    layout = layout_of(f"{dataset_id}: returns of its {returns.size} episodes",
                       "episode return", "episodes")
    return {"data": [bars], "layout": {**layout, "bargap": 0.02}}


def coverage_png(dataset) -> bytes:
    """The grid world's coverage map, drawn as ``offbench qerror`` draws it."""
    refs = dataset_refs(dataset, GAMMA)
    best = refs["best"]
    return gridmaps.coverage_png(refs["env"], refs["support"], best["states"], dataset.id,
                                 best["return"])


def _space(meta: dict[str, Any], key: str) -> str:
    raw = meta.get(key)
    try:
        space = json.loads(raw) if isinstance(raw, str) else raw
    except ValueError:
        return esc(raw)
    if not isinstance(space, dict):
        return "unknown"
    if space.get("type") == "Discrete":
        return esc(f"Discrete({space.get('n')})")
    return esc(f"{space.get('type')} shape {tuple(space.get('shape') or ())} "
               f"dtype {space.get('dtype')}")


def _ref(entry: dict[str, Any], which: str) -> str:
    score = entry.get(f"ref_{which}_score")
    return (f"{esc('n/a' if score is None else f'{score:g}')} "
            f"<span class=\"note\">({esc(entry.get(f'ref_{which}_source') or 'source not recorded')})</span>")


def facts(did: str, entry: dict[str, Any], manifest: dict[str, Any] | None) -> list:
    """The card's definition list: what the catalog and the manifest say."""
    meta = entry.get("metadata", {})
    files = entry.get("files", {})
    items = [
        ("environment", f"{code(entry.get('env_id'))} (version {esc(entry.get('env_version'))})"),
        ("observation space", _space(meta, "observation_space")),
        ("action space", _space(meta, "action_space")),
        ("steps", esc(entry.get("total_steps"))),
        ("episodes", esc(entry.get("total_episodes"))),
        ("quality level", esc(quality(did))),
        ("behaviour policy", esc(meta.get("policy", "unknown"))),
        ("mean episode return", esc(f"{entry.get('mean_return')} (normalized "
                                    f"{entry.get('normalized_mean_return')})")),
        ("reference min (random)", _ref(entry, "min")),
        ("reference max (expert)", _ref(entry, "max")),
        *measure_items(entry),
    ]
    for name, info in sorted(files.items()):
        items.append((f"{name}", f"sha256 {code(info.get('sha256'))}, "
                                 f"{esc(info.get('size'))} bytes"))
    if manifest is not None:
        items.append(("manifest.json", f"content sha256 {code(manifest.get('content_sha256'))}"
                                       f", format {esc(manifest.get('format'))}"))
    items += [
        ("download", f"<pre>offbench download {esc(did)}</pre>"),
        ("in Python", f"<pre>from offbench.data import load_dataset\n"
                      f"dataset = load_dataset({esc(repr(did))})</pre>"),
        ("made by", f"<pre>{esc(entry.get('command'))}</pre>"
                    f"<span class=\"note\">in {esc(entry.get('collect_seconds'))} s</span>"),
    ]
    if "coverage" in entry:
        items.append(("grid world", esc(
            f"observation {entry.get('observation')}; coverage {entry['coverage']:.0%} "
            f"({entry.get('pairs_in_dataset')}/{entry.get('valid_pairs')} pairs); "
            f"support-optimal return {entry.get('support_optimal_return')} (reaches the goal: "
            f"{'yes' if entry.get('support_optimal_reaches_goal') else 'no'})")))
    for key in ("note", "superseded_by", "superseded_reason"):
        if entry.get(key):
            items.append((key.replace("_", " "), esc(entry[key])))
    return items


def measure_items(entry: dict[str, Any]) -> list[tuple[str, str]]:
    """TQ and SACo (Schweighofer et al. 2022) with their bases, or why there is none."""
    detail = entry.get("measures") if isinstance(entry.get("measures"), dict) else {}
    why = detail.get("note") or "not recorded"
    tq, saco = entry.get("tq"), entry.get("saco")
    tq_text = (f"{tq:.3f} <span class=\"note\">(the mean episode return between reference min "
               "= 0 and reference max = 1)</span>" if tq is not None
               else esc(f"none: {detail.get('tq_note') or why}"))
    if saco is None:
        saco_text = esc(f"none: {detail.get('saco_note') or why}")
    else:
        saco_text = (f"{saco:.3f} <span class=\"note\">({esc(detail.get('unique_pairs'))} unique "
                     f"(state, action) pairs / {esc(detail.get('reference_unique_pairs'))} in "
                     f"{code(detail.get('saco_reference'))}; {esc(detail.get('counting'))})</span>")
    return [("trajectory quality (TQ)", tq_text), ("state-action coverage (SACo)", saco_text)]


def build_card(did: str, entry: dict[str, Any], leaderboard: str | None, tables: Path
               ) -> str:
    """The page body of one card; a coverage map ``offbench qerror`` left in the
    leaderboard folder ``tables`` is used, not drawn again (inline, so a card is one file)."""
    mpath = catalog.bundled_mirror() / str(entry.get("manifest", {}).get("path", ""))
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8")) if mpath.is_file() else None
    except (OSError, ValueError):
        manifest = None
    items = facts(did, {**entry, **measures.standard_fields(did, entry)}, manifest)
    if leaderboard:
        items.insert(0, ("leaderboard", f'<a href="../{esc(leaderboard)}">results on '
                                        f"{esc(did)}</a>"))
    dataset, where = load_data(did, entry)
    body = [dl(items), "<h2>Episode returns</h2>\n"]
    if dataset is None:
        body.append(f"<p>The data is {esc(where)}: no histogram. "
                    f"<code>offbench download {esc(did)}</code> installs it.</p>\n")
    else:
        body.append(figure("returns", return_histogram(dataset.episode_returns, did)))
        body.append(f'<p class="note">Every episode, read from the {esc(where)} (its sha256 '
                    "checked); the last one may be cut by the collection budget.</p>\n")
        if "coverage" in entry:
            drawn = tables / f"{dataset_folder(did)}{COVERAGE_SUFFIX}"
            png = drawn.read_bytes() if drawn.is_file() else coverage_png(dataset)
            body.append(f'<h2>Coverage</h2>\n<img class="map" src="data:image/png;base64,'
                        f'{base64.b64encode(png).decode()}" alt="coverage map of {esc(did)}">\n')
    return "".join(body)
