"""``offbench ope`` behind the CLI: find a dataset's complete runs, check them all, run the
estimators on each trained agent, write one JSON per run and a Markdown table.

Every refusal (a run of another dataset, a run without a checkpoint, a Q-based estimator
named for an agent without Q-values) comes before any estimator runs. Agents are
rebuilt the one way runs are loaded (:func:`offbench.runs.load_agent`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from offbench.agents import spec
from offbench.data.split import DEFAULT_FRACTION, Split, validation_split
from offbench.errors import InvalidInputError
from offbench.fs import atomic_write
from offbench.ope.base import Estimator, normalized
from offbench.ope.exact import exact_value, grid_env_of
from offbench.ope.metrics import MIN_POLICIES, dope_metrics
from offbench.ope.td import agent_gamma
from offbench.runs import (
    CHECKPOINT,
    CONFIG,
    EVALS,
    SUMMARY,
    WEIGHTS,
    has_file,
    has_weights,
    load_agent,
    parse_jsonl,
    run_file,
    run_json,
    stored_runs,
    with_split_defaults,
)

KIND = "offbench-ope/1"
OPE_FILE = "ope.json"  # the whole document, beside one JSON per run and ope.md


def run_split(run: RunRef, dataset) -> tuple[Split | None, dict[str, Any]]:
    """The held-out episodes a run's estimates score on, and what the estimate records:
    the run's own split when it trained on the training episodes only (``split = train``
    in its protocol), else the default split of data it also trained on."""
    proto = with_split_defaults(run_json(run.path, CONFIG).get("protocol") or {})
    trained_on_all = proto["split"] != "train"
    fraction = DEFAULT_FRACTION if trained_on_all else float(proto["split_fraction"])
    seed = 0 if trained_on_all else int(proto["split_seed"])
    if not dataset.sha256:
        return None, {}
    split = validation_split(dataset, fraction, seed)
    return split, {"fraction": fraction, "seed": seed,
                   "heldout_episodes": int(len(split.heldout_episodes)),
                   "trained_on_heldout": trained_on_all}


@dataclass(frozen=True)
class RunRef:
    rel: str  # "<dataset>/<algo>/seed<k>"
    path: Path
    algo: str
    seed: int


def find_runs(runs_dir: Path, dataset, algos: list[str] | None, seeds: list[int] | None
              ) -> list[RunRef]:
    """The complete runs of ``dataset`` under ``runs_dir`` (or ``runs_dir`` itself when it
    is one run folder), filtered by ``algos`` and ``seeds``; each checked to be of it."""
    runs_dir, slug = Path(runs_dir), dataset.id.replace("/", "__")
    if (runs_dir / CONFIG).is_file():
        stored = [("/".join(runs_dir.absolute().parts[-3:]), runs_dir)]
    else:
        stored = [(s.rel, s.path) for s in stored_runs(runs_dir) if s.problem is None]
    others = sorted({rel.split("/")[0].replace("__", "/") for rel, _ in stored} - {dataset.id})
    found = []
    for rel, path in stored:
        parts = rel.split("/")
        if len(parts) != 3 or not parts[2].startswith("seed") or not has_file(path, SUMMARY):
            continue
        if len(stored) > 1 and parts[0] != slug:
            continue  # another dataset's runs beside this one's: not asked for
        record = run_json(path, CONFIG)
        _check_dataset(record, rel, dataset)
        ref = RunRef(rel, path, str(record.get("algo", parts[1])), int(parts[2][4:]))
        if (algos is None or ref.algo in algos) and (seeds is None or ref.seed in seeds):
            found.append(ref)
    if not found:
        raise InvalidInputError(
            f"no complete run of {dataset.id} in {runs_dir}"
            + (f" for --algos {','.join(algos)}" if algos else "")
            + (f" --seeds {','.join(map(str, seeds))}" if seeds else "")
            + (f" (it holds runs of {', '.join(others[:3])})" if others else "")
            + f"; train some with `offbench eval --dataset {dataset.id}`")
    return sorted(found, key=lambda r: (r.algo, r.seed))


def _check_dataset(record: dict[str, Any], rel: str, dataset) -> None:
    """Refuse a run trained on another dataset (or on other data under the same id)."""
    data = record.get("dataset") or {}
    rid, sha = data.get("id"), data.get("sha256")
    if rid != dataset.id:
        raise InvalidInputError(f"run {rel} was trained on {rid}, not on {dataset.id}: pass "
                                f"--dataset {rid}, or the runs of {dataset.id}")
    if sha and dataset.sha256 and sha != dataset.sha256:
        raise InvalidInputError(f"run {rel} was trained on other data under {dataset.id} "
                                f"(sha256 {sha[:12]}, installed {dataset.sha256[:12]}): "
                                "reinstall the dataset it was trained on")


def check_runs(runs: list[RunRef], estimators: list[Estimator], explicit: bool
               ) -> dict[str, list[Estimator]]:
    """Per run, the estimators that apply; refuse, before any work, a run without a
    checkpoint and (when the user named the estimators) a Q-based one for an agent
    without Q-values. With the default set, those are left out of that run's row."""
    plan = {}
    for run in runs:
        if not has_weights(run.path):
            raise InvalidInputError(
                f"run {run.rel} has no {CHECKPOINT} or {WEIGHTS} (the committed v1 runs keep "
                "neither; `offbench leaderboard pack --keep-weights` keeps them): train your "
                f"own with `offbench eval --algo {run.algo} --dataset "
                f"{run.rel.split('/')[0].replace('__', '/')} --seeds {run.seed}` and pass "
                "--runs runs")
        has_q = spec(run.algo).has_q_values
        needs = [e.name for e in estimators if e.needs_q]
        if explicit and needs and not has_q:
            raise InvalidInputError(
                f"{', '.join(needs)} need(s) Q-values, but {run.algo} ({run.rel}) has none; "
                f"drop them from --estimators or leave out --algos {run.algo}")
        plan[run.rel] = [e for e in estimators if has_q or not e.needs_q]
    return plan


def online_score(run: RunRef) -> dict[str, Any]:
    """The run's final evaluation: update, mean return, normalized score."""
    evals = parse_jsonl(run_file(run.path, EVALS), path=run.path / EVALS)
    last = evals[-1] if evals else {}
    return {k: last.get(k) for k in ("update", "mean_return", "normalized")}


def estimate_run(run: RunRef, agent: Any, dataset, estimators: list[Estimator],
                 grid=None) -> dict[str, Any]:
    """Every estimator's result on one run, with exact V^pi and errors on a grid world."""
    split, split_record = run_split(run, dataset)
    heldout = None if split is None else split.heldout
    # The grid worlds' data are one-step samples from every state, not episodes from S:
    # value the policy from S, where its online score starts.
    initial = None if grid is None else grid.state_to_obs(np.array([grid.start_state]))
    results: dict[str, Any] = {}
    exact: dict[str, Any] = {}
    for est in estimators:
        start = time.perf_counter()
        res = (est.estimate(agent, dataset, heldout=heldout, initial=initial)
               if est.estimates_value else est.estimate(agent, dataset, heldout=heldout))
        entry = {**res.to_json(), "seconds": round(time.perf_counter() - start, 3),
                 # how a reader (the leaderboard's offline selection) ranks by it
                 "higher_is_better": bool(est.higher_is_better),
                 "estimates_value": bool(est.estimates_value)}
        if grid is not None and est.estimates_value:
            gamma = float(res.details.get("gamma") or res.details.get("config", {}).get(
                "gamma") or agent_gamma(agent))
            truth = exact.setdefault(gamma, exact_value(grid, agent, dataset, gamma, initial))
            entry["exact_value"] = truth["value"]
            entry["exact_error"] = res.value - truth["value"]
            true_norm = normalized(dataset, truth["value"])
            entry["exact_error_normalized"] = (None if true_norm is None or res.normalized
                                               is None else res.normalized - true_norm)
        results[est.name] = entry
    return {"kind": KIND, "run": run.rel, "algo": run.algo, "seed": run.seed,
            "dataset": {"id": dataset.id, "sha256": dataset.sha256},
            "online": online_score(run), "estimates": results,
            "exact": {str(g): {"value": t["value"], "start_value": t["start_value"]}
                      for g, t in exact.items()} or None,
            "initial_states": "the env's start state" if grid is not None
            else "the dataset's episode starts",
            "split": split_record or None}


def run_ope(runs: list[RunRef], plan: dict[str, list[Estimator]], dataset, out: Path
            ) -> dict[str, Any]:
    """Estimate every run (checked by :func:`check_runs`), write ``<algo>-seed<k>.json``
    per run, ``ope.json`` and ``ope.md`` into ``out``; the whole document."""
    grid = grid_env_of(dataset)
    docs = []
    for run in runs:
        doc = estimate_run(run, load_agent(run.path), dataset, plan[run.rel], grid)
        atomic_write(out / run_filename(run), json.dumps(doc, indent=2, sort_keys=True) + "\n")
        docs.append(doc)
    names = list(dict.fromkeys(n for d in docs for n in d["estimates"]))
    kinds = {e.name: e for ests in plan.values() for e in ests}
    summary = {"kind": KIND, "dataset": {"id": dataset.id, "sha256": dataset.sha256},
               "grid_world": grid is not None, "runs": [d["run"] for d in docs],
               "metrics": dope_table(docs, names, kinds)}
    atomic_write(out / OPE_FILE, json.dumps({**summary, "per_run": docs}, indent=2,
                                              sort_keys=True) + "\n")
    atomic_write(out / "ope.md", render_markdown(dataset, docs, names, summary["metrics"]))
    return {**summary, "per_run": docs, "out": str(out)}


def run_filename(run: RunRef) -> str:
    return f"{run.algo.replace(':', '.').replace('/', '_')}-seed{run.seed}.json"


def dope_table(docs: list[dict[str, Any]], names: list[str], kinds: dict[str, Estimator]
               ) -> dict[str, Any]:
    """Per estimator, the DOPE metrics over the runs that have both numbers (value
    estimators in normalized points)."""
    out = {}
    for name in names:
        est = kinds[name]
        key = "normalized" if est.estimates_value else "value"
        pairs = [(d["estimates"][name][key], d["online"]["normalized"]) for d in docs
                 if name in d["estimates"] and d["estimates"][name][key] is not None
                 and d["online"]["normalized"] is not None]
        m = dope_metrics([p[0] for p in pairs], [p[1] for p in pairs],
                         est.higher_is_better, est.estimates_value)
        if m is not None:
            out[name] = m
    return out


def _f(x: Any, digits: int = 1) -> str:
    return "" if x is None else f"{x:.{digits}f}"


def render_markdown(dataset, docs: list[dict[str, Any]], names: list[str],
                    metrics: dict[str, Any]) -> str:
    """The per-run table (normalized points; TD error and agreement as they are) and the
    DOPE metrics; on a grid world also exact V^pi and each value estimate's exact error."""
    grid = any(d["exact"] for d in docs)
    held = {(d.get("split") or {}).get("trained_on_heldout") for d in docs} - {None}
    trained = ("the agents trained on all the data" if held == {True} else
               "the agents never saw them" if held == {False} else
               "some agents trained on them: see each run's split")
    head = ["run", "online"] + names
    if grid:
        head += ["V^pi exact"] + [f"{n} error" for n in names
                                  if any("exact_error" in d["estimates"].get(n, {}) for d in docs)]
    lines = [f"# Offline policy evaluation: {dataset.id}", "",
             "Value estimates (fqe, init_q) and online scores in normalized points "
             "(a discounted value on the undiscounted references' scale); td = mean squared "
             f"TD error on held-out episodes (lower is better; {trained}); agree = share "
             "of the data's actions the policy takes.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for d in docs:
        cells = [d["run"], _f(d["online"]["normalized"])]
        for n in names:
            e = d["estimates"].get(n)
            cells.append("" if e is None else _f(e["normalized"]) if e["normalized"] is not None
                         else _f(e["value"], 3))
        if grid:
            fqe_truth = next((e["exact_value"] for e in d["estimates"].values()
                              if "exact_value" in e), None)
            cells.append(_f(normalized(dataset, fqe_truth)) if fqe_truth is not None else "")
            cells += [_f(d["estimates"][n].get("exact_error_normalized")) for n in names
                      if n in d["estimates"] and "exact_error" in d["estimates"][n]]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Offline selection (DOPE metrics)", ""]
    if not metrics:
        lines.append(f"Needs at least {MIN_POLICIES} runs with an online score.")
    else:
        lines += ["| estimator | policies | abs error | Spearman rho | regret@1 |",
                  "|---|---|---|---|---|"]
        lines += [f"| {n} | {m['policies']} | {_f(m['abs_error'])} | {_f(m['spearman'], 2)} | "
                  f"{_f(m['regret_at_1'])} |" for n, m in metrics.items()]
    return "\n".join(lines) + "\n"
