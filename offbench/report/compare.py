"""`offbench compare`: algorithms side by side on recorded runs, with honest uncertainty.

Per dataset and algorithm: final score mean ± std, IQM with a 95% bootstrap CI. Per
pair (A, B), in the order given: P(A > B) = Mann-Whitney U / (n_A n_B) over seeds
(ties 1/2) and a 95% bootstrap CI of mean(A) - mean(B). Across datasets with
reference scores, P(A > B) is averaged over the datasets both were run on (rliable's
"average probability of improvement"). An external method is named as
``package.module:Class``, exactly as it was passed to ``offbench eval``.

Like for like (:mod:`offbench.report.protocols`): on each dataset the compared runs must
share one protocol (updates, evaluation cadence and episodes, precision, data), else the
comparison is refused unless ``allow_mixed``; ``run_missing`` trains with the protocol of
the runs it will be compared with, and never into a committed runs folder.
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path
from typing import Any

from offbench.data import catalog_entries, load_dataset
from offbench.errors import InvalidInputError, UnknownIdError, did_you_mean
from offbench.report import stats
from offbench.report.folders import check_can_train
from offbench.report.protocols import check_like_for_like, existing_runs, planned_protocol
from offbench.report.runs_index import Run, RunIndex, algo_folder, scan_runs
from offbench.runs import missing_seeds
from offbench.train import TrainRequest, ensure_runs, options_for


def check_algos(algos: list[str]) -> None:
    """At least two algorithms, each named once: ``dql,dql`` compares a method with
    itself (P = 0.50, a difference of 0) and would read as a result."""
    if len(algos) < 2:
        raise InvalidInputError("compare needs at least two algorithms: --algos A,B[,C...]")
    seen: dict[str, str] = {}
    for algo in algos:
        folder = algo_folder(algo)  # pkg.mod:Class and pkg.mod.Class are one method's runs
        if folder in seen:
            same = algo if seen[folder] == algo else f"{seen[folder]} and {algo}"
            raise InvalidInputError(
                f"--algos names {same} twice; name each algorithm once, e.g. --algos "
                f"{seen[folder]},{next(a for a in ('diql', 'iql') if a != seen[folder])}")
        seen[folder] = algo


def _r(x: float | None) -> float | None:
    return None if x is None else round(float(x), 4)


def select(index: RunIndex, dataset_id: str, algo: str) -> list[Run]:
    """Runs of ``algo`` (its registered name, or its folder name) on ``dataset_id``."""
    folder = algo_folder(algo)
    return sorted((r for r in index.runs if r.dataset_id == dataset_id
                   and (r.algo == algo or r.path.parent.name == folder)), key=lambda r: r.seed)


def _score(run: Run, kind: str) -> float:
    return run.final_normalized if kind == "normalized" else run.final_return


def _datasets(index: RunIndex, runs_dir, algos: list[str], datasets: list[str] | None
              ) -> list[str]:
    """The datasets to compare on, or one line saying why there is nothing to compare."""
    known = sorted({r.algo for r in index.runs})
    if not any(select(index, d, a) for d in index.datasets() for a in algos):
        raise UnknownIdError(
            f"no complete runs of {', '.join(algos)} under {runs_dir}."
            f"{did_you_mean(algos[0], known)} Known: {', '.join(known) or 'none'}; "
            "pass --run-missing to train them"
        )
    if datasets is None:
        return [d for d in index.datasets() if any(select(index, d, a) for a in algos)]
    unknown = [d for d in datasets if d not in index.datasets()]
    if unknown and not any(select(index, d, a) for d in datasets for a in algos):
        raise UnknownIdError(
            f"no runs on dataset {unknown[0]} under {runs_dir}."
            f"{did_you_mean(unknown[0], index.datasets())} Pass --run-missing to train them"
        )
    return datasets


def _row(algo: str, rs: list[Run], kind: str, reps: int, seed: int) -> dict[str, Any]:
    if not rs:
        return {"algo": algo, "n_seeds": 0}
    scores = [_score(r, kind) for r in rs]
    m, s = stats.mean_std(scores)
    lo, hi = stats.stratified_bootstrap_ci(scores, stats.iqm, reps=reps, seed=seed)
    return {"algo": algo, "n_seeds": len(rs), "seeds": [r.seed for r in rs],
            "mean": _r(m), "std": _r(s), "iqm": _r(stats.iqm(scores)),
            "iqm_ci": [_r(lo), _r(hi)], "per_seed": [_r(v) for v in scores],
            "num_updates": sorted({r.num_updates for r in rs})}


def _pairs(groups: dict[str, list[Run]], algos: list[str], kind: str, reps: int,
           seed: int) -> list[dict[str, Any]]:
    pairs = []
    for a, b in combinations(algos, 2):
        if not groups[a] or not groups[b]:
            continue
        xa = [_score(r, kind) for r in groups[a]]
        xb = [_score(r, kind) for r in groups[b]]
        lo, hi = stats.difference_ci(xa, xb, reps=reps, seed=seed)
        pairs.append({"a": a, "b": b, "p_a_beats_b": _r(stats.probability_of_improvement(xa, xb)),
                      "diff_mean": _r(sum(xa) / len(xa) - sum(xb) / len(xb)),
                      "diff_ci": [_r(lo), _r(hi)]})
    return pairs


def _dataset_section(index: RunIndex, did: str, algos: list[str], reps: int,
                     seed: int, allow_mixed: bool) -> dict[str, Any]:
    groups = {a: select(index, did, a) for a in algos}
    present = [r for rs in groups.values() for r in rs]
    mixed = check_like_for_like(present, did, allow_mixed, "compare")
    kind = "normalized" if present and all(
        r.final_normalized is not None for r in present) else "return"
    folders = {algo_folder(a) for a in algos}
    return {
        "dataset_id": did, "score": kind, "mixed_protocols": mixed,
        "rows": [_row(a, rs, kind, reps, seed) for a, rs in groups.items()],
        "pairs": _pairs(groups, algos, kind, reps, seed),
        "excluded": [e.as_dict() for e in index.excluded_for(did)
                     # algo None: a whole archive or dataset folder, every algorithm's
                     if e.algo in algos or e.algo is None or e.path.split("/")[1] in folders],
    }


def compare(
    runs_dir: str | Path,
    algos: list[str],
    datasets: list[str] | None = None,
    *,
    expected_sha: dict[str, str] | None = None,
    reps: int = stats.DEFAULT_REPS,
    seed: int = stats.DEFAULT_SEED,
    lookup: bool = True,
    allow_mixed: bool = False,
) -> dict[str, Any]:
    """The comparison as a JSON-able dict (see the module docstring)."""
    check_algos(algos)
    stats.check_reps(reps)
    index = scan_runs(runs_dir, expected_sha=expected_sha, lookup=lookup)
    missing = [a for a in algos if not any(select(index, d, a) for d in index.datasets())]
    per_dataset = [_dataset_section(index, did, algos, reps, seed, allow_mixed)
                   for did in _datasets(index, runs_dir, algos, datasets)]
    overall = []
    for a, b in combinations(algos, 2):
        ps = [p["p_a_beats_b"] for d in per_dataset if d["score"] == "normalized"
              for p in d["pairs"] if p["a"] == a and p["b"] == b]
        if ps:
            overall.append({"a": a, "b": b, "p_a_beats_b": _r(sum(ps) / len(ps)),
                            "datasets": len(ps)})
    return {"runs": str(runs_dir), "algos": algos, "datasets": per_dataset,
            "overall": overall, "missing": missing,
            "statistics": f"percentile bootstrap, {reps} resamples, RNG seed {seed}"}


def run_missing(
    runs_dir: str | Path,
    algos: list[str],
    datasets: list[str],
    seeds: list[int],
    overrides: dict[str, Any],
    quiet: bool = True,
    allow_mixed: bool = False,
) -> None:
    """Train the algorithm x dataset x seed runs not yet under ``runs_dir`` (reusing the rest),
    with the protocol of the runs already there for these algorithms on that dataset
    (flags in ``overrides`` on top: one that would differ from them is refused)."""
    check_algos(algos)
    if not datasets:
        raise InvalidInputError("--run-missing needs --datasets: name the dataset(s) to train "
                                "on, e.g. --datasets offbench/cartpole/dqlrnd-v0")
    per_algo = options_for(algos, overrides)
    plans = []
    for did in datasets:  # every check first: nothing trains if one dataset is refused
        dataset = load_dataset(did, download=did in catalog_entries())
        todo = [f"{a} seed {s}" for a in algos for s in missing_seeds(a, did, seeds, runs_dir)]
        check_can_train(runs_dir, todo, "compare --run-missing")
        protocol = planned_protocol(existing_runs(runs_dir, dataset, algos), overrides, did,
                                    allow_mixed, "compare --run-missing")
        plans += [(TrainRequest.build(algo, did, seeds, runs_dir, per_algo[algo],
                                      protocol=protocol, resume=True, quiet=quiet), dataset)
                  for algo in algos]
    for request, dataset in plans:
        ensure_runs(request, dataset, allow_mixed=allow_mixed)


def render_markdown(doc: dict[str, Any]) -> str:
    """The comparison as Markdown tables (what the CLI prints, minus colour)."""
    def f(x: float | None, nd: int = 1) -> str:
        return "n/a" if x is None else f"{x:.{nd}f}"

    lines = []
    for d in doc["datasets"]:
        lines += [f"## `{d['dataset_id']}` (final {d['score']})", "",
                  "| algorithm | seeds | mean ± std | IQM [95% CI] |", "| --- | --- | --- | --- |"]
        for row in d["rows"]:
            if not row["n_seeds"]:
                lines.append(f"| {row['algo']} | 0 | no runs | |")
                continue
            lines.append(f"| {row['algo']} | {row['n_seeds']} | {f(row['mean'])} ± "
                         f"{f(row['std'])} | {f(row['iqm'])} [{f(row['iqm_ci'][0])}, "
                         f"{f(row['iqm_ci'][1])}] |")
        if d["pairs"]:
            lines += ["", "| A vs B | P(A > B) | mean(A) - mean(B) [95% CI] |",
                      "| --- | --- | --- |"]
            for p in d["pairs"]:
                lines.append(f"| {p['a']} vs {p['b']} | {f(p['p_a_beats_b'], 2)} | "
                             f"{f(p['diff_mean'])} [{f(p['diff_ci'][0])}, {f(p['diff_ci'][1])}] |")
        for e in d["excluded"]:
            lines.append(f"- excluded `{e['path']}`: {e['reason']}")
        if d.get("mixed_protocols"):
            lines.append(f"- MIXED PROTOCOLS (--allow-mixed): {d['mixed_protocols']}")
        lines.append("")
    if doc["overall"]:
        lines += ["## across datasets (mean P(A > B) over datasets with reference scores)", "",
                  "| A vs B | P(A > B) | datasets |", "| --- | --- | --- |"]
        lines += [f"| {p['a']} vs {p['b']} | {f(p['p_a_beats_b'], 2)} | {p['datasets']} |"
                  for p in doc["overall"]]
    return "\n".join(lines) + "\n"
