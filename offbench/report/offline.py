"""Offline selection in the leaderboard: what a user who cannot test online would get.

Where ``offbench ope`` has written its results beside a dataset's runs,

    <runs>/ope/<stem>/ope.json      (``offbench ope``'s default --out)

each algorithm's row gains ``offline_selected``: the final score of the seed that an
estimator (:data:`SELECTOR`, FQE, by default) ranks first among the row's seeds, beside
the oracle's (the best seed's final score) and the difference (regret). The dataset's
document gains ``ope``: the estimators' DOPE metrics over the dataset's runs and each
run's (estimate, online score) pair, which the site plots. Without an ``ope.json`` the
documents are as before, byte for byte: the committed v1 tables have none.

The file is data people share: read only as JSON of the expected shape, of this dataset
and data (sha256), else one line naming the file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from offbench.errors import InvalidInputError
from offbench.ope.driver import KIND, OPE_FILE
from offbench.report.runs_index import dataset_folder

OPE_FOLDER = "ope"  # <runs>/ope/<stem>/: offbench ope's default --out
SELECTOR = "fqe"  # the estimator whose first-ranked seed is the offline-selected one
MAX_OPE_BYTES = 64 << 20


def ope_folder(runs: str | Path, dataset_id: str) -> Path:
    """Where ``offbench ope`` writes (by default) and the leaderboard reads a dataset's
    results."""
    return Path(runs) / OPE_FOLDER / dataset_folder(dataset_id)


def _number(x: Any) -> float | None:
    ok = isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
    return float(x) if ok else None


def read_ope(runs: str | Path, dataset_id: str, sha256: str | None) -> dict[str, Any] | None:
    """The dataset's ``ope.json`` beside its runs, checked; None when there is none."""
    path = ope_folder(runs, dataset_id) / OPE_FILE
    if not path.is_file():
        return None
    bad = f"{path}: {{}}; rerun `offbench ope --runs {runs} --dataset {dataset_id}` or delete it"
    try:
        if path.stat().st_size > MAX_OPE_BYTES:
            raise ValueError
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        raise InvalidInputError(bad.format("not readable JSON")) from None
    if not isinstance(doc, dict) or doc.get("kind") != KIND or not isinstance(
            doc.get("per_run"), list) or not isinstance(doc.get("dataset"), dict):
        raise InvalidInputError(bad.format(f"not an {KIND} document"))
    if doc["dataset"].get("id") != dataset_id or (
            sha256 and doc["dataset"].get("sha256") not in (None, sha256)):
        raise InvalidInputError(bad.format(
            f"the results of other data ({doc['dataset'].get('id')}, sha256 "
            f"{str(doc['dataset'].get('sha256'))[:12]})"))
    return doc


def _estimates(doc: dict[str, Any], name: str) -> dict[tuple[str, int], dict[str, Any]]:
    """(algo, seed) -> the run's entry for estimator ``name`` (runs without it left out)."""
    found = {}
    for run in doc["per_run"]:
        if not isinstance(run, dict) or not isinstance(run.get("estimates"), dict):
            continue
        entry = run["estimates"].get(name)
        if isinstance(entry, dict) and _number(entry.get("value")) is not None \
                and isinstance(run.get("seed"), int):
            found[(str(run.get("algo")), run["seed"])] = entry
    return found


def select_row(row: dict[str, Any], scored: dict[tuple[str, int], dict[str, Any]],
               selector: str) -> dict[str, Any] | None:
    """One row's offline-selected seed (ties: the first seed) and the oracle's."""
    finals = [(seed, v) for seed, v in zip(row["seeds"], row["final"]["per_seed"], strict=True)
              if v is not None]
    picks = [(seed, v, scored[(row["algo"], seed)]) for seed, v in finals
             if (row["algo"], seed) in scored]
    if not picks:
        return None
    higher = picks[0][2].get("higher_is_better", selector != "td") is not False
    sign = 1.0 if higher else -1.0
    best = max(range(len(picks)), key=lambda i: (sign * picks[i][2]["value"], -i))
    seed, score, _ = picks[best]
    oracle_seed, oracle = max(finals, key=lambda sv: (sv[1], -sv[0]))
    return {"estimator": selector, "seed": seed, "score": score, "oracle_seed": oracle_seed,
            "oracle": oracle, "regret": round(oracle - score, 4),
            "seeds_scored": len(picks)}


def _points(doc: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """Per estimator, each run's estimate (normalized points where it has them) and
    online final score, in the runs' order."""
    names = sorted({n for r in doc["per_run"] if isinstance(r, dict)
                    for n in (r.get("estimates") or {})})
    out: dict[str, list[dict[str, Any]]] = {}
    for name in names:
        for (algo, seed), e in sorted(_estimates(doc, name).items()):
            run = next(r for r in doc["per_run"] if r.get("algo") == algo
                       and r.get("seed") == seed)
            online = _number((run.get("online") or {}).get("normalized"))
            norm = _number(e.get("normalized"))
            out.setdefault(name, []).append({
                "algo": algo, "seed": seed, "online": online,
                "estimate": norm if norm is not None else e["value"],
                "scale": "normalized" if norm is not None else "value",
                "exact": _number(e.get("exact_value"))})
    return out


def add_offline_selection(doc: dict[str, Any], runs: str | Path,
                          selector: str = SELECTOR) -> None:
    """Add the rows' ``offline_selected`` and the document's ``ope`` where the dataset
    has OPE results beside its runs; leave ``doc`` as it is otherwise."""
    did = doc["dataset"]["dataset_id"]
    ope = read_ope(runs, did, doc["dataset"].get("sha256"))
    if ope is None:
        return
    scored = _estimates(ope, selector)
    for row in doc["rows"]:
        picked = select_row(row, scored, selector)
        if picked is not None:
            row["offline_selected"] = picked
    metrics = ope.get("metrics") if isinstance(ope.get("metrics"), dict) else {}
    doc["ope"] = {"source": f"{OPE_FOLDER}/{dataset_folder(did)}/{OPE_FILE}",
                  "selector": selector, "score": doc["score"],
                  "metrics": {k: v for k, v in sorted(metrics.items()) if isinstance(v, dict)},
                  "points": _points(ope)}


def fmt(x: Any, nd: int = 1) -> str:
    return "" if _number(x) is None else f"{x:.{nd}f}"


def markdown_lines(doc: dict[str, Any]) -> list[str]:
    """The table's offline-selection section; nothing without OPE results."""
    ope = doc.get("ope")
    if not ope:
        return []
    lines = ["## Offline selection", "",
             f"From `{ope['source']}` (`offbench ope`): per algorithm, the final score of "
             f"the seed that {ope['selector']} ranks first (offline-selected) beside the best "
             "seed's (oracle); regret = oracle - offline-selected.", "",
             "| algorithm | offline-selected (seed) | oracle (seed) | regret | seeds scored |",
             "| --- | --- | --- | --- | --- |"]
    for row in doc["rows"]:
        sel = row.get("offline_selected")
        if sel:
            lines.append(f"| {row['algo']} | {fmt(sel['score'])} ({sel['seed']}) | "
                         f"{fmt(sel['oracle'])} ({sel['oracle_seed']}) | "
                         f"{fmt(sel['regret'])} | {sel['seeds_scored']}/{row['n_seeds']} |")
    if ope["metrics"]:
        lines += ["", "Over all the dataset's scored runs (DOPE metrics, normalized points):",
                  "", "| estimator | policies | abs error | Spearman rho | regret@1 |",
                  "| --- | --- | --- | --- | --- |"]
        lines += [f"| {n} | {m.get('policies')} | {fmt(m.get('abs_error'))} | "
                  f"{fmt(m.get('spearman'), 2)} | {fmt(m.get('regret_at_1'))} |"
                  for n, m in ope["metrics"].items()]
    return [*lines, ""]


def split_lines(protocol: dict[str, Any]) -> list[str]:
    """A header line when the runs trained on the training split only; none otherwise
    (the tables of runs trained on all the data are as they were)."""
    if "train" not in protocol.get("split", []):
        return []
    return [f"- split: trained on the training episodes only (held out: "
            f"{', '.join(map(str, protocol.get('split_fraction', [])))} of the episodes, "
            f"split seed {', '.join(map(str, protocol.get('split_seed', [])))}), so the "
            "held-out ones can select a policy offline"]
