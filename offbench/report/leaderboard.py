"""Leaderboard tables from run directories: per dataset Markdown, CSV, JSON and a curve PNG.

Files, for a dataset id ``ns/name-vN`` (stem ``ns__name-vN``, the runs' folder name):

    <out>/<stem>.md  .csv  .json  .png     one dataset's table, data and learning curves
    <out>/README.md                         summary across datasets, aggregate IQM overall
                                            and per quality level

The stem is the whole folder name, dots included: ``lab/cp-1.5m-v0`` and
``lab/cp-1.9m-v0`` get ``lab__cp-1.5m-v0.md`` and ``lab__cp-1.9m-v0.md``.

Every number is a function of the run files alone (no timestamps, sorted keys, fixed
float formats, a seeded bootstrap, PNGs without a Software tag), so rebuilding from the
same runs gives byte-identical files. Files are written by :func:`offbench.fs.atomic_write`,
all under one lock (``<out>/.lock``): two ``eval`` runs finishing at once serialize their
updates and a reader never sees a half-written table.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Iterable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock

from offbench.data import catalog_entries
from offbench.errors import InvalidInputError
from offbench.fs import atomic_write, temp_name
from offbench.report import curves as curve_mod
from offbench.report import offline, stats
from offbench.report.folders import REGENERATE, claim_folder, tables_folder
from offbench.report.protocols import check_like_for_like
from offbench.report.runs_index import Run, RunIndex, dataset_folder, scan_runs
from offbench.runs import BEST_NOTE, LAST_K, SCORE_RULES, SUMMARY

KIND = "offbench-leaderboard/1"
README = "README.md"
LOCK = ".lock"
DEFAULT_WINDOW = 5
# Grid-world files beside a dataset's table, written by `offbench qerror` (report.qerror).
QERROR_SUFFIX = "-qerror"
COVERAGE_SUFFIX = "-coverage.png"
POLICY_SUFFIX = "-policy.png"
STATS_NOTE = (
    "Final score = the last evaluation of each seed. mean ± std: sample std (ddof=1) over "
    "seeds. IQM: mean of the middle 50% of seeds (fractional weights at the quartiles). "
    "95% CI: percentile bootstrap, {reps} resamples of seeds, RNG seed {seed}. "
    "Best = best evaluation of each seed (secondary, optimistic)."
)
# Protocol v2 (a build given a score rule) says which rule the headline is, and what the
# columns that v1 tables never had mean. A build without a rule writes v1's tables.
RULE_WORDS = {"last": "the last evaluation",
              "last3": f"the mean of the last {LAST_K} evaluations' mean returns (all of "
                       f"them in a run with fewer)"}
STATS_NOTE_V2 = (
    "Final score (protocol score = \"{rule}\") = {final} of each seed. mean ± std: sample "
    "std (ddof=1) over seeds. IQM: mean of the middle 50% of seeds (fractional weights at "
    "the quartiles). 95% CI: percentile bootstrap, {reps} resamples of seeds, RNG seed "
    "{seed}. Best = best evaluation of each seed (secondary; " + BEST_NOTE + "). Final "
    "eval = one evaluation of many episodes after the last update, on starts no curve "
    "evaluation used, recorded apart from the curve; se = its standard error over episodes."
)
THROUGHPUT_NOTE = (
    "seed-updates/s = gradient updates summed over the row's seeds, per second of "
    "training time (evaluation and pre-training excluded; worker processes that ran side "
    f"by side each count their own seconds), from each run's {SUMMARY}"
)
CURVES_NOTE = (
    "Curves: per seed, a centred moving average over {window} evaluations whose window "
    "shrinks at both ends (so the first and last points are those evaluations themselves "
    "and the last point is the final score), then the mean over seeds with a shaded 95% "
    "bootstrap CI; dots: the raw (unsmoothed) mean over seeds at each evaluation."
)


def stats_note(reps: int, seed: int, rule: str | None = None) -> str:
    """The statistics line of a table: v1's (``rule`` None) or v2's for ``rule``."""
    if rule is None:
        return STATS_NOTE.format(reps=reps, seed=seed)
    return STATS_NOTE_V2.format(reps=reps, seed=seed, rule=rule, final=RULE_WORDS[rule])


def check_rule(rule: str | None) -> None:
    """Refuse a score rule that is not one of :data:`offbench.runs.SCORE_RULES`."""
    if rule is not None and rule not in SCORE_RULES:
        raise InvalidInputError(f"--score must be one of {', '.join(SCORE_RULES)} (the "
                                f"headline score of protocol v2), got {rule!r}")


def slug(dataset_id: str) -> str:
    """The file stem of a dataset's tables: its run folder's name (``run_path``'s rule)."""
    return dataset_folder(dataset_id)


def table_file(out: Path, dataset_id: str, ext: str) -> Path:
    """``<out>/<stem>.<ext>``; never ``with_suffix``, which would cut an id at its last dot."""
    return out / f"{slug(dataset_id)}.{ext}"


def _r(x: float | None, nd: int = 4) -> float | None:
    """Round for the JSON files, so tables do not depend on the last float bit."""
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def _fmt(x: float | None, nd: int = 1) -> str:
    return "n/a" if x is None else f"{x:.{nd}f}"


def dump_json(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def check_writable(out: Path, keep: Iterable[str | Path] = ()) -> Path:
    """Create ``out`` and prove a file can be made there, before any work starts; a
    folder of the user's (files offbench did not write besides ``keep``) is refused and
    left as it was, and one that is not is marked as offbench's (``folders.claim_folder``).

    A permission, read-only or full-disk error stays an ``OSError`` (the CLI names it in
    one line); a path through a regular file is a bad ``--out``.
    """
    try:
        claim_folder(out, keep)
    except (FileExistsError, NotADirectoryError):
        raise InvalidInputError(f"--out {out} is not a folder; pass a folder for the tables"
                                ) from None
    except FileNotFoundError:  # a pseudo file system (/proc, /sys) makes no folders
        raise InvalidInputError(f"--out {out} cannot be created (no such folder can exist "
                                "there); pass a folder on a normal disk") from None
    probe = out / temp_name("probe")
    probe.open("xb").close()
    probe.unlink()
    return out


@contextmanager
def locked(out: Path):
    """Hold ``<out>/.lock`` (across processes) while a build writes."""
    check_writable(out)
    with FileLock(str(out / LOCK)):
        yield


def _unique(values: Iterable[Any]) -> list[Any]:
    """Distinct non-None values in a fixed order (lists and dicts too, compared as JSON)."""
    seen = {json.dumps(v, sort_keys=True, default=str): v for v in values if v is not None}

    def order(key: str) -> tuple:
        v = seen[key]
        is_number = isinstance(v, int | float) and not isinstance(v, bool)
        return (0, v, "") if is_number else (1, 0, key)

    return [seen[k] for k in sorted(seen, key=order)]


def score_kind(runs: list[Run]) -> str:
    """'normalized' when every run has a normalized final score, else 'return'."""
    return "normalized" if runs and all(r.final_normalized is not None for r in runs) else "return"


def score_stats(values: list[float | None], reps: int, seed: int) -> dict[str, Any]:
    """mean, std, IQM [95% CI] and every seed's value of one score (None: missing)."""
    have = [v for v in values if v is not None]
    out: dict[str, Any] = {"mean": None, "std": None, "iqm": None, "iqm_ci": [None, None],
                           "per_seed": [_r(v) for v in values]}
    if have:
        m, s = stats.mean_std(have)
        lo, hi = stats.stratified_bootstrap_ci(have, stats.iqm, reps=reps, seed=seed)
        out.update(mean=_r(m), std=_r(s), iqm=_r(stats.iqm(have)), iqm_ci=[_r(lo), _r(hi)])
    return out


def final_eval_column(runs: list[Run], kind: str, reps: int, seed: int
                      ) -> dict[str, Any] | None:
    """The final evaluations apart from the curve, when every seed of the row has one."""
    finals = [r.final_eval for r in runs]
    key, err = ("normalized", "normalized_stderr") if kind == "normalized" else \
        ("mean_return", "stderr")
    if any(f is None or f.get(key) is None for f in finals):
        return None
    errors = [f.get(err) for f in finals]
    known = [e for e in errors if e is not None]
    return {**score_stats([f[key] for f in finals], reps, seed),
            "episodes": _unique(f["episodes"] for f in finals),
            "stderr_per_seed": [_r(e) for e in errors],
            "stderr_mean": _r(float(np.mean(known))) if known else None}


def v2_columns(runs: list[Run], kind: str, reps: int, seed: int) -> dict[str, Any]:
    """What a v2 row has beside the headline: both score rules and the best evaluation
    per seed, and the final evaluation (None: the runs have none)."""
    best = score_stats([r.best(kind) for r in runs], reps, seed)
    return {"final_last": score_stats([r.score(kind, "last") for r in runs], reps, seed),
            "final_last3": score_stats([r.score(kind, "last3") for r in runs], reps, seed),
            "best": {**best, "update_per_seed": [r.best_update for r in runs]},
            "final_eval": final_eval_column(runs, kind, reps, seed)}


def algo_row(algo: str, runs: list[Run], kind: str, out: Path, reps: int,
             seed: int, rule: str | None = None) -> dict[str, Any]:
    """One leaderboard row: final score statistics over the seeds of one algorithm
    (``rule``: v2's headline and columns; None: v1's row, as it always was)."""
    finals = [r.final_normalized if kind == "normalized" else r.final_return for r in runs]
    if rule is not None:
        finals = [r.score(kind, rule) for r in runs]
    bests = [b for b in (r.best_normalized if kind == "normalized" else r.best_return
                         for r in runs) if b is not None]
    raw = [r.final_return for r in runs]
    m, s = stats.mean_std(finals)
    lo, hi = stats.stratified_bootstrap_ci(finals, stats.iqm, reps=reps, seed=seed)
    rm, rs = stats.mean_std(raw)
    bm, bs = stats.mean_std(bests) if bests else (None, None)
    wall = [r.wall_time_s for r in runs if r.wall_time_s is not None]
    group = runs[0].path.parent
    row = {
        "algo": algo,
        "seeds": [r.seed for r in runs],
        "n_seeds": len(runs),
        "num_updates": _unique(r.num_updates for r in runs),
        "final": {"mean": _r(m), "std": _r(s), "iqm": _r(stats.iqm(finals)),
                  "iqm_ci": [_r(lo), _r(hi)], "per_seed": [_r(v) for v in finals]},
        "final_return": {"mean": _r(rm), "std": _r(rs), "per_seed": [_r(v) for v in raw]},
        "best": {"mean": _r(bm), "std": _r(bs)},
        "seed_updates_per_s": _r(seed_updates_per_s(runs), 1),
        "wall_time_s": _r(float(np.mean(wall)), 1) if wall else None,
        "configs": Path(os.path.relpath(group, out)).as_posix(),
        "algo_class": _unique(r.config.get("algo_class") for r in runs),
    }
    if rule is not None:
        row.update(v2_columns(runs, kind, reps, seed))
    return row


def seed_updates_per_s(runs: list[Run]) -> float | None:
    """Seed-updates/s of a row (``THROUGHPUT_NOTE``): all its updates over all the training
    seconds spent on them. A run of a k-seed stack trained for t seconds at k n / t
    seed-updates/s stands for t / k of them, so a stack's time counts once."""
    rates = [r.seed_updates_per_s for r in runs]
    if not runs or any(v is None for v in rates):
        return None
    seconds = sum(r.num_updates / v for r, v in zip(runs, rates, strict=True))
    return sum(r.num_updates for r in runs) / seconds


def dataset_doc(index: RunIndex, dataset_id: str, out: Path, reps: int = stats.DEFAULT_REPS,
                seed: int = stats.DEFAULT_SEED, mixed: str | None = None,
                window: int = DEFAULT_WINDOW, rule: str | None = None) -> dict[str, Any]:
    """Everything one dataset's table says, as a JSON-able dict (``mixed``: what
    ``--allow-mixed`` let through, said in the header; ``rule``: protocol v2's score
    rule, None for v1's table)."""
    runs = [r for r in index.runs if r.dataset_id == dataset_id]
    kind = score_kind(runs)
    rows = [algo_row(a, index.select(dataset_id, a), kind, out, reps, seed, rule)
            for a in index.algos(dataset_id)]
    rows.sort(key=lambda row: (-row["final"]["iqm"], row["algo"]))
    info = index.datasets_info[dataset_id].as_dict()
    grid = grid_info(dataset_id)
    if grid is not None:
        info["grid"] = grid
        for row in rows:
            row["reaches_goal"] = sum(v is not None and v > grid["stuck_return"]
                                      for v in row["final_return"]["per_seed"])
    protocols = [r.protocol for r in runs]
    protocol = {key: _unique(p.get(key) for p in protocols)
                for key in sorted({k for p in protocols for k in p})}
    doc = {
        "kind": KIND,
        "dataset": info,
        "score": kind,
        "protocol": protocol,
        "offbench_versions": _unique(r.config.get("offbench_version") for r in runs),
        "git_commits": _unique(r.config.get("git_commit") for r in runs),
        "statistics": stats_note(reps, seed, rule),
        "throughput": THROUGHPUT_NOTE,
        "curves": CURVES_NOTE.format(window=window),
        "mixed_protocols": mixed,
        "rows": rows,
        "excluded": [e.as_dict() for e in index.excluded_for(dataset_id)],
    }
    if rule is not None:  # v2: the rule, and the CPUs the runs trained on
        doc.update(score_rule=rule, best_note=BEST_NOTE, machines=_unique(
            (r.config.get("machine") or {}).get("cpu") for r in runs))
    return doc


def grid_info(dataset_id: str) -> dict[str, Any] | None:
    """What the catalog knows exactly about a grid-world dataset: coverage and the
    support-optimal return (the best any policy using only in-data actions can reach)."""
    entry = catalog_entries().get(dataset_id) or {}
    if "support_optimal_return" not in entry:
        return None
    horizon = int(entry["metadata"].get("recipe", {}).get("horizon", 100))
    return {"support_optimal_return": entry["support_optimal_return"],
            "support_optimal_reaches_goal": entry["support_optimal_reaches_goal"],
            "coverage": entry["coverage"], "observation": entry["observation"],
            # every step costs 1 by default: a policy that never arrives scores -horizon
            "stuck_return": -float(horizon)}


def grid_lines(doc: dict[str, Any], out: Path | None) -> list[str]:
    """The header lines of a grid-world table: what the data allows, and the pictures."""
    grid, did = doc["dataset"].get("grid"), doc["dataset"]["dataset_id"]
    if grid is None:
        return []
    lines = [f"- support-optimal return = {grid['support_optimal_return']:g} (the best return "
             "of a policy using only in-data actions; exact) beside ref_min and ref_max; "
             f"coverage {grid['coverage']:.0%} of the (state, action) pairs; observation "
             f"{grid['observation']}; reaches goal = seeds whose final return is above "
             f"{grid['stuck_return']:g}, the return of never arriving"]
    stem = slug(did)
    links = [(f"{stem}{QERROR_SUFFIX}.md", "Q error against Q* and Q_bc"),
             (f"{stem}{COVERAGE_SUFFIX}", "coverage map"),
             (f"{stem}{POLICY_SUFFIX}", "greedy policies")]
    found = [f"[{label}]({name})" for name, label in links
             if out is None or (out / name).exists()]
    if found:
        lines.append(f"- grid world: {', '.join(found)}")
    return lines


def _listing(values: list[Any]) -> str:
    return ", ".join(str(v) for v in values) if values else "unknown"


def render_markdown(doc: dict[str, Any], out: Path | None = None) -> str:
    """One dataset's leaderboard as Markdown (header, table, excluded runs)."""
    ds, proto = doc["dataset"], doc["protocol"]
    grid = ds.get("grid")
    unit = "normalized score" if doc["score"] == "normalized" else "return (no reference scores)"
    lines = [
        f"# Leaderboard: `{ds['dataset_id']}`",
        "",
        "Generated by `offbench leaderboard build` from the recorded runs; do not edit by hand.",
        "",
        f"- dataset sha256: `{ds['sha256']}` (checked against: {ds['sha_source']})",
        f"- environment: `{ds['env_id']}`",
        f"- reference scores: random (ref_min_score) = {_fmt(ds['ref_min_score'], 2)}"
        f" ({ds['ref_min_source'] or 'source not recorded'});"
        f" expert (ref_max_score) = {_fmt(ds['ref_max_score'], 2)}"
        f" ({ds['ref_max_source'] or 'source not recorded'})",
        f"- protocol: {_listing(proto.get('num_updates', []))} updates, evaluation every "
        f"{_listing(proto.get('eval_every', []))} updates with "
        f"{_listing(proto.get('eval_episodes', []))} greedy episodes; "
        f"final score = {rule_words(doc)}",
        f"- offbench version: {_listing(doc['offbench_versions'])}; "
        f"commit: {_listing(doc['git_commits'])}",
        f"- statistics: {doc['statistics']}",
        f"- throughput: {doc['throughput']}",
        *([f"- MIXED PROTOCOLS (built with --allow-mixed, not like for like): "
           f"{doc['mixed_protocols']}"] if doc.get("mixed_protocols") else []),
        *label_lines(doc),
        *grid_lines(doc, out),
        *offline.split_lines(proto),
        "",
        f"Scores are the final {unit}.",
        "",
        "| algorithm | final (mean ± std) | IQM [95% CI] | seeds | updates | final return "
        + ("| reaches goal " if grid else "") + "| best (secondary) | seed-updates/s | configs |",
        "| --- | --- | --- | --- | --- | --- |" + (" --- |" if grid else "")
        + " --- | --- | --- |",
    ]
    for row in doc["rows"]:
        f, raw, best = row["final"], row["final_return"], row["best"]
        reach = f"| {row.get('reaches_goal', 0)}/{row['n_seeds']} " if grid else ""
        lines.append(
            f"| {row['algo']} | {_fmt(f['mean'])} ± {_fmt(f['std'])} "
            f"| {_fmt(f['iqm'])} [{_fmt(f['iqm_ci'][0])}, {_fmt(f['iqm_ci'][1])}] "
            f"| {row['n_seeds']} | {_listing(row['num_updates'])} "
            f"| {_fmt(raw['mean'])} ± {_fmt(raw['std'])} {reach}| {_fmt(best['mean'])} "
            f"| {_fmt(row['seed_updates_per_s'], 0)} | [runs]({row['configs']}/) |"
        )
    if not doc["rows"]:
        lines.append("| (no complete runs) | | | | | | | | |")
    lines += v2_section(doc)
    lines += ["", f"![learning curves]({table_file(Path(), ds['dataset_id'], 'png')})", "",
              doc["curves"], ""]
    lines += offline.markdown_lines(doc)
    lines += excluded_section(doc["excluded"])
    return "\n".join(lines) + "\n"


def rule_words(doc: dict[str, Any]) -> str:
    """What a table's final score is: v1's last evaluation, or its v2 rule."""
    rule = doc.get("score_rule")
    return "last evaluation" if rule is None else f"{RULE_WORDS[rule]} (score = \"{rule}\")"


def _pm(cell: dict[str, Any] | None) -> str:
    return "-" if cell is None else f"{_fmt(cell['mean'])} ± {_fmt(cell['std'])}"


def v2_section(doc: dict[str, Any]) -> list[str]:
    """A v2 table's second table: each score rule, the best evaluation (optimistic) and
    the final evaluation apart from the curve; none in a v1 table."""
    if doc.get("score_rule") is None or not doc["rows"]:
        return []
    lines = ["", "Every score rule (mean ± std over seeds; the JSON has each seed's):", "",
             "| algorithm | last evaluation | last 3 evaluations | best (optimistic, oracle) "
             "| final eval | final eval se (mean over seeds) | final eval episodes |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for row in doc["rows"]:
        fe = row.get("final_eval")
        lines.append(
            f"| {row['algo']} | {_pm(row['final_last'])} | {_pm(row['final_last3'])} "
            f"| {_pm(row['best'])} | {_pm(fe)} "
            f"| {'-' if fe is None else _fmt(fe['stderr_mean'], 2)} "
            f"| {'-' if fe is None else _listing(fe['episodes'])} |")
    if doc.get("machines"):
        lines += ["", f"CPUs the runs trained on: {_listing(doc['machines'])}."]
    return lines


def excluded_section(excluded: list[dict[str, Any]]) -> list[str]:
    if not excluded:
        return ["Excluded runs: none."]
    lines = ["## Excluded runs (not averaged in)", ""]
    lines += [f"- `{e['path']}`: {e['reason']}" for e in excluded]
    return lines


CSV_COLUMNS = [
    "dataset_id", "dataset_sha256", "score", "algo", "n_seeds", "seeds", "num_updates",
    "final_mean", "final_std", "final_iqm", "final_iqm_ci_low", "final_iqm_ci_high",
    "final_return_mean", "final_return_std", "best_mean", "best_std", "seed_updates_per_s",
    "wall_time_s", "configs",
]


def render_csv(doc: dict[str, Any]) -> str:
    """One row per algorithm, flat columns (see ``CSV_COLUMNS``)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS + (CSV_V2_COLUMNS if doc.get("score_rule") else []))
    for row in doc["rows"]:
        f = row["final"]
        cells = [
            doc["dataset"]["dataset_id"], doc["dataset"]["sha256"], doc["score"], row["algo"],
            row["n_seeds"], " ".join(map(str, row["seeds"])),
            " ".join(map(str, row["num_updates"])), f["mean"], f["std"], f["iqm"],
            f["iqm_ci"][0], f["iqm_ci"][1], row["final_return"]["mean"],
            row["final_return"]["std"], row["best"]["mean"], row["best"]["std"],
            row["seed_updates_per_s"], row["wall_time_s"], row["configs"],
        ]
        cells += v2_cells(doc, row)
        writer.writerow(["" if c is None else c for c in cells])
    return buf.getvalue()


# A v2 table's CSV columns after v1's (a v1 table has none of them).
CSV_V2_COLUMNS = ["score_rule", "final_last_mean", "final_last3_mean", "final_eval_mean",
                  "final_eval_std", "final_eval_stderr_mean", "final_eval_episodes"]


def v2_cells(doc: dict[str, Any], row: dict[str, Any]) -> list[Any]:
    if doc.get("score_rule") is None:
        return []
    fe = row.get("final_eval") or {}
    return [doc["score_rule"], row["final_last"]["mean"], row["final_last3"]["mean"],
            fe.get("mean"), fe.get("std"), fe.get("stderr_mean"),
            " ".join(map(str, fe.get("episodes", [])))]


def aggregate(docs: list[dict[str, Any]], reps: int, seed: int) -> dict[str, dict[str, Any]]:
    """Per algorithm: IQM over all its normalized final scores, CI stratified by dataset."""
    per_algo: dict[str, list[list[float]]] = {}
    for doc in docs:
        if doc["score"] != "normalized":
            continue
        for row in doc["rows"]:
            per_algo.setdefault(row["algo"], []).append(row["final"]["per_seed"])
    out = {}
    for algo, strata in per_algo.items():
        lo, hi = stats.stratified_bootstrap_ci(strata, stats.iqm, reps=reps, seed=seed)
        pooled = [v for s in strata for v in s]
        out[algo] = {"iqm": _r(stats.iqm(pooled)), "iqm_ci": [_r(lo), _r(hi)],
                     "datasets": len(strata), "runs": len(pooled)}
    return out


# The standard datasets' quality levels, in the order a reader compares them. The grid
# world's full/partial/narrow are coverage patterns, each already one column of the table.
LEVELS = ("random", "medium", "expert", "dqlrnd")


def quality(dataset_id: str) -> str:
    """The dataset's quality level, the name before its version: 'medium', 'partial'."""
    return dataset_id.rsplit("/", 1)[-1].rsplit("-v", 1)[0]


def level_aggregates(docs: list[dict[str, Any]], reps: int, seed: int
                     ) -> dict[str, dict[str, dict[str, Any]]]:
    """Per standard quality level (:data:`LEVELS`), :func:`aggregate` over that level's
    datasets with reference scores (every environment's medium-v0 pools into 'medium')."""
    by_level: dict[str, list[dict[str, Any]]] = {}
    for doc in docs:
        level = quality(doc["dataset"]["dataset_id"])
        if doc["score"] == "normalized" and level in LEVELS:
            by_level.setdefault(level, []).append(doc)
    return {lv: aggregate(by_level[lv], reps, seed) for lv in LEVELS if lv in by_level}


def level_section(docs: list[dict[str, Any]], algos: list[str], reps: int, seed: int
                  ) -> list[str]:
    """The README's table of aggregate IQM [95% CI] per algorithm and quality level."""
    levels = level_aggregates(docs, reps, seed)
    if not levels:
        return []
    counts = {lv: max(a["datasets"] for a in agg.values()) for lv, agg in levels.items()}
    header = ["algorithm"] + [f"{lv} ({n} dataset{'s' * (n != 1)})" for lv, n in counts.items()]
    lines = ["Aggregate IQM [95% CI] per quality level (the level is the dataset name before "
             "its version; pooled and resampled as the aggregate above):", "",
             "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for algo in algos:
        cells = [algo]
        for agg in levels.values():
            a = agg.get(algo)
            cells.append("-" if a is None else f"{_fmt(a['iqm'])} [{_fmt(a['iqm_ci'][0])}, "
                         f"{_fmt(a['iqm_ci'][1])}]")
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def _protocol_line(d: dict[str, Any]) -> str:
    p = d["protocol"]
    return (f"- `{d['dataset']['dataset_id']}` (sha256 `{str(d['dataset']['sha256'])[:12]}`): "
            f"{_listing(p.get('num_updates', []))} updates, eval every "
            f"{_listing(p.get('eval_every', []))}, {_listing(p.get('eval_episodes', []))} "
            f"episodes; score: {d['score']}")


def docs_rule(docs: list[dict[str, Any]]) -> str | None:
    """The score rule of a folder's tables (one, :func:`folder_rule`); None: v1."""
    rules = _unique(d.get("score_rule") for d in docs)
    return rules[0] if rules else None


def render_readme(docs: list[dict[str, Any]], reps: int, seed: int,
                  extra: list[str] | None = None,
                  unplaced: list[dict[str, Any]] | None = None) -> str:
    """The summary across datasets: IQM [95% CI] per algorithm and dataset, plus aggregate
    (``unplaced``: excluded runs in folders that name no dataset, listed with the rest)."""
    docs = sorted(docs, key=lambda d: d["dataset"]["dataset_id"])
    rule = docs_rule(docs)
    agg = aggregate(docs, reps, seed)
    normalized = [d for d in docs if d["score"] == "normalized"]
    algos = sorted({row["algo"] for d in docs for row in d["rows"]},
                   key=lambda a: (-(agg.get(a, {}).get("iqm") or -np.inf), a))
    lines = [
        "# offbench leaderboards",
        "",
        "Generated by `offbench leaderboard build`; do not edit by hand. Each cell is the IQM "
        "of the final normalized score over seeds with its 95% stratified-bootstrap CI "
        "(raw return where a dataset has no reference scores); click a dataset for "
        "mean ± std, seeds, updates, curves and the runs' configs.",
        "",
        f"Statistics: {stats_note(reps, seed, rule)} The aggregate IQM pools "
        f"every seed of every dataset with reference scores ({len(normalized)} here), "
        "resampling seeds within each dataset.",
        "",
        f"Regenerate everything (runs, Q-error table, these files): `{REGENERATE}` (the "
        "protocol is that file); only the tables: `offbench leaderboard build "
        f"--runs <its runs folder> --out <this folder>{_score_flag(rule)}`.",
        "",
        *[f"Submission: {x}" for x in _unique(d.get("label") for d in docs)],
        *([""] if any(d.get("label") for d in docs) else []),
    ]
    header = ["algorithm"] + [
        f"[{d['dataset']['dataset_id']}]({table_file(Path(), d['dataset']['dataset_id'], 'md')})"
        for d in docs
    ] + ["aggregate IQM [95% CI]"]
    lines += ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for algo in algos:
        cells = [algo]
        for d in docs:
            row = next((r for r in d["rows"] if r["algo"] == algo), None)
            if row is None:
                cells.append("-")
                continue
            f = row["final"]
            cells.append(f"{_fmt(f['iqm'])} [{_fmt(f['iqm_ci'][0])}, {_fmt(f['iqm_ci'][1])}] "
                         f"(n={row['n_seeds']})")
        a = agg.get(algo)
        cells.append("-" if a is None else
                     f"{_fmt(a['iqm'])} [{_fmt(a['iqm_ci'][0])}, {_fmt(a['iqm_ci'][1])}] "
                     f"({a['datasets']}/{len(normalized)} datasets)")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", *level_section(docs, algos, reps, seed)]
    lines += ["Protocol per dataset:", "", *map(_protocol_line, docs), ""]
    lines += list(extra or [])
    excluded = [e for d in docs for e in d["excluded"]] + list(unplaced or [])
    lines += excluded_section(excluded)
    return "\n".join(lines) + "\n"


def _score_flag(rule: str | None) -> str:
    return "" if rule is None else f" --score {rule}"


def read_docs(out: Path) -> list[dict[str, Any]]:
    """The per-dataset JSON documents already in ``out``."""
    docs = []
    for path in sorted(out.glob("*.json")):
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(doc, dict) and doc.get("kind") == KIND:
            docs.append(doc)
    return docs


MAX_WINDOW = 10_000  # evaluations; a curve longer than this is not a leaderboard's


def label_lines(doc: dict[str, Any]) -> list[str]:
    """A submission's label (``offbench submit``: which method, on how many of the
    protocol's datasets and seeds); tables without one (the committed) have no line."""
    return [f"- submission: {doc['label']}"] if doc.get("label") else []


def write_dataset(index: RunIndex, did: str, out: Path, curves: bool, window: int, reps: int,
                  seed: int, mixed: str | None = None, label: str | None = None,
                  rule: str | None = None) -> list[str]:
    """One dataset's .json/.csv/.md (and .png) files; returns their names."""
    doc = dataset_doc(index, did, out, reps, seed, mixed=mixed, window=window, rule=rule)
    offline.add_offline_selection(doc, index.root)  # only where OPE results exist
    if label:
        doc["label"] = label
    files = {"json": dump_json(doc), "csv": render_csv(doc), "md": render_markdown(doc, out)}
    if curves:
        files["png"] = curve_mod.plot_dataset(index, did, window=window, reps=min(reps, 1000),
                                              seed=seed)
    for ext, data in files.items():
        atomic_write(table_file(out, did, ext), data)
    return [table_file(out, did, ext).name for ext in files]


def folder_rule(out: Path, todo: list[str], asked: str | None) -> str | None:
    """The score rule of this build: ``asked``, else that of the tables already in
    ``out`` (None: v1). The README sums every table there, so a table it keeps that
    scores by another rule is refused in one line."""
    kept = [d for d in read_docs(out)
            if (d.get("dataset") or {}).get("dataset_id") not in todo]
    found = {d.get("score_rule") for d in kept}
    if asked is None and len(found) <= 1:
        return next(iter(found), None)
    other = sorted(str(r or "v1's last") for r in found - {asked})
    if other:
        raise InvalidInputError(
            f"the tables in {out} score by {' and '.join(other)}"
            f"{'' if asked is None else f', not --score {asked}'}; rebuild them all with "
            "one --score (omit --datasets), or pass another --out")
    return asked


def check_protocols(index: RunIndex, todo: list[str], allow_mixed: bool) -> dict[str, str]:
    """Per dataset, the runs must share one protocol (precision included): refused in one
    line before anything is written, unless ``allow_mixed`` (then: what was mixed)."""
    found = {}
    for did in todo:
        runs = [r for r in index.runs if r.dataset_id == did]
        mixed = check_like_for_like(runs, did, allow_mixed, "leaderboard build")
        if mixed:
            found[did] = mixed
    return found


def build_leaderboards(
    runs: str | Path,
    out: str | Path | None = None,
    *,
    datasets: list[str] | None = None,
    expected_sha: dict[str, str] | None = None,
    window: int = DEFAULT_WINDOW,
    reps: int = stats.DEFAULT_REPS,
    seed: int = stats.DEFAULT_SEED,
    curves: bool = True,
    lookup: bool = True,
    allow_mixed: bool = False,
    label: str | None = None,
    score: str | None = None,
) -> dict[str, Any]:
    """Rebuild the leaderboard files of ``datasets`` (default: every dataset with runs).
    ``label``: a submission's, said in each table and the README (``offbench submit``).
    ``score``: protocol v2's headline rule ('last' or 'last3'), whose tables also carry
    every rule, the best and the final evaluation per seed; None: the rule of the tables
    already in ``out``, and v1's tables (the last evaluation, as always) where they have none.

    ``out`` defaults to ``<runs>/leaderboard`` (never into a committed leaderboard: see
    :mod:`offbench.report.folders`). The README is rebuilt from every per-dataset JSON in
    ``out``, so updating one dataset (as ``eval`` does after a run) keeps the summary
    whole. A dataset whose runs differ in protocol is refused unless ``allow_mixed``.
    Returns what was written and which runs were excluded. Bad arguments, a missing runs
    folder, mixed protocols and an unwritable ``out`` fail before anything is written.
    """
    runs, out = Path(runs), tables_folder(runs, out)
    if not 1 <= window <= MAX_WINDOW:
        raise InvalidInputError(
            f"--window must be a number of evaluations from 1 to {MAX_WINDOW}, got {window}")
    stats.check_reps(reps)
    check_rule(score)
    index = scan_runs(runs, expected_sha=expected_sha, lookup=lookup)
    if not index.runs and not index.excluded:  # an empty summary would hide the mistake
        raise InvalidInputError(
            f"no runs under {runs} (no <dataset>/<algo>/seed<k>/ folders); train some with "
            f"`offbench eval --out {runs}` or pass --runs DIR")
    todo = sorted(datasets) if datasets is not None else index.datasets()
    mixed = check_protocols(index, todo, allow_mixed)
    rule = folder_rule(out, todo, score)
    check_writable(out, keep=[runs])  # after the runs folder is known to exist: out may hold it
    written: list[str] = []
    with locked(out):
        for did in todo:
            if did in index.datasets_info:
                written += write_dataset(index, did, out, curves, window, reps, seed,
                                         mixed.get(did), label, rule)
        extra = []
        # Every Q-error table (the committed gridworld-qerror.md matches the pattern too).
        tables = sorted(p.name for p in out.glob(f"*{QERROR_SUFFIX}.md"))
        if tables:
            extra = ["Grid-world Q error against the exact references (the paper's Table 1): "
                     + ", ".join(f"[{t}]({t})" for t in tables), ""]
        unplaced = [e.as_dict() for e in index.excluded if e.dataset_id is None]
        atomic_write(out / README, render_readme(read_docs(out), reps, seed, extra, unplaced))
        written.append(README)
    return {
        "runs": str(runs), "out": str(out), "written": written,
        "included": len(index.runs),
        "excluded": [e.as_dict() for e in index.excluded if e.dataset_id in todo
                     or (e.dataset_id is None and datasets is None)],
        "datasets": todo, "mixed_protocols": mixed,
    }
