"""Grid-world Q error against exact Q* and Q_bc (the DIQL paper's Table 1), maps, heat maps.

For a trained agent, over every (state, action) of the grid's decision states, and for each
reference R in {Q*, Q_bc}:

    total error     = sum_{s,a} |Q(s, a) - R(s, a)|       (Table 1's "total error")
    overestimation  = mean_{s,a} (Q(s, a) - R(s, a))       (Table 1's "overestimation")

each also restricted to in-dataset pairs (the pair occurs in the training data) and
out-of-dataset pairs. The in and out totals add up to the total; the in and out means are
means over their own pairs. Q* is the env's exact optimum; Q_bc the batch-constrained one
(value iteration through in-dataset pairs only, :mod:`offbench.envs.support`), the fixed
point in-sample learners approach; both at the agent's gamma. Agents are trained by the
library's ``run_seeds`` (the same run directories as ``offbench eval``); an existing
complete run is reused, not retrained (``train=False``: never trained, a missing run is an
error). Runs are like for like (:mod:`offbench.report.protocols`): missing runs train with
the protocol of the runs already there, and a flag asking for another (``--steps 3000``
beside 1000-update runs) is refused, never silently answered with the old runs. Runs go
to ``offbench.train.DEFAULT_RUNS`` and tables to ``<runs>/leaderboard`` by default; a
committed runs folder is read, never trained into. Only algorithms whose spec says
``has_q_values`` can be scored (BC's outputs are policy logits).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from offbench.agents import builtin_names, spec
from offbench.data import catalog_entries, load_dataset
from offbench.envs import make_env
from offbench.envs.evaluate import env_id_of, env_kwargs_of
from offbench.envs.gridworld import GridWorldEnv
from offbench.envs.support import references, support_from_data
from offbench.errors import DamagedDataError, InvalidInputError
from offbench.fs import atomic_write
from offbench.report import GRID_DATASET, gridmaps, stats
from offbench.report.curves import figure_png, plt
from offbench.report.folders import MARKER, check_can_train, committed_root, tables_folder
from offbench.report.gridmaps import greedy_rollout
from offbench.report.leaderboard import (
    COVERAGE_SUFFIX,
    POLICY_SUFFIX,
    QERROR_SUFFIX,
    check_writable,
    dump_json,
    excluded_section,
    locked,
    slug,
)
from offbench.report.protocols import existing_runs, planned_protocol
from offbench.report.runs_index import Excluded, scan_runs
from offbench.runs import (
    CHECKPOINT,
    SUMMARY,
    has_file,
    load_agent,
    load_checkpoint,
    missing_seeds,
    run_path,
)
from offbench.train import DEFAULT_RUNS, TrainRequest, ensure_runs, options_for

# The built-in algorithms with Q-values, as their specs say (dql, cql, iql, diql).
DEFAULT_ALGOS = tuple(name for name in builtin_names() if spec(name).has_q_values)
BASENAME = "gridworld-qerror"  # the v0 table's name, still linked where it exists

KIND = "offbench-qerror/2"
METRICS = ("total", "total_in", "total_out", "over", "over_in", "over_out")
BC_METRICS = tuple(f"bc_{m}" for m in METRICS)
LABELS = {
    "total": "total error", "total_in": "total error, in-dataset",
    "total_out": "total error, out-of-dataset", "over": "overestimation",
    "over_in": "overestimation, in-dataset", "over_out": "overestimation, out-of-dataset",
}
# The DIQL paper's Table 1 (total error, overestimation) against its tabular Q-learning truth.
PAPER_TABLE1 = {"dql": (1385.5, 3.68), "cql": (1254.1, -5.09), "iql": (418.6, 2.15),
                "diql": (392.8, 1.96)}
COMPARABILITY = (
    "What is comparable: the definitions (sum of |Q - Q*| over pairs, mean of Q - Q*), the "
    "sign of each method's mean error and the order of the methods. What is not: the "
    "magnitudes. The paper publishes neither its map nor its reward scale nor its dataset, "
    "and takes its truth from tabular Q-learning; offbench's map, rewards (-1 per step), "
    "gamma and pair count are its own, so a total of 400 there and here measure different "
    "things."
)


def qerror_basename(dataset_id: str) -> str:
    """``<leaderboard stem>-qerror``: each dataset's table beside its leaderboard."""
    return f"{slug(dataset_id)}{QERROR_SUFFIX}"


def q_errors(q: np.ndarray, q_star: np.ndarray, in_dataset: np.ndarray) -> dict[str, Any]:
    """Table 1's errors of ``q`` against ``q_star`` (both (S, A)); ``in_dataset`` (S, A) bool.

    A split with no pairs gets ``None`` for its mean (its total is 0).
    """
    q, q_star = np.asarray(q, dtype=np.float64), np.asarray(q_star, dtype=np.float64)
    mask = np.asarray(in_dataset, dtype=bool)
    if q.shape != q_star.shape or mask.shape != q.shape:
        raise ValueError(f"shapes differ: Q {q.shape}, Q* {q_star.shape}, mask {mask.shape}")
    diff = q - q_star

    def avg(x: np.ndarray) -> float | None:
        return float(x.mean()) if x.size else None

    return {
        "total": float(np.abs(diff).sum()),
        "total_in": float(np.abs(diff[mask]).sum()),
        "total_out": float(np.abs(diff[~mask]).sum()),
        "over": float(diff.mean()),
        "over_in": avg(diff[mask]),
        "over_out": avg(diff[~mask]),
        "n_in": int(mask.sum()),
        "n_out": int((~mask).sum()),
    }


def grid_env(dataset, gamma: float):
    """The grid world the dataset was collected on, with ground truth at ``gamma``."""
    env_id = env_id_of(dataset)
    inner = make_env(env_id, **env_kwargs_of(dataset)).unwrapped
    if not isinstance(inner, GridWorldEnv):
        raise InvalidInputError(
            f"dataset {dataset.id} is from {env_id}, not a grid world; qerror needs exact Q*: "
            f"use --dataset {GRID_DATASET} or another grid-world dataset"
        )
    return GridWorldEnv(layout=inner.layout, step_reward=inner.step_reward,
                        goal_reward=inner.goal_reward, gamma=gamma,
                        observation=inner.observation)


def horizon_of(dataset) -> int:
    """The time limit of the dataset's env (100 for offbench's grid worlds)."""
    return int(gym.spec(env_id_of(dataset)).max_episode_steps or 100)


def in_dataset_mask(dataset, env) -> np.ndarray:
    """(decision states, actions) bool: which pairs occur in the dataset."""
    return support_from_data(env, dataset.observations, dataset.actions)[env.decision_states()]


def dataset_refs(dataset, gamma: float) -> dict[str, Any]:
    """The env at ``gamma``, the dataset's support and its exact references there."""
    env = grid_env(dataset, gamma)
    support = support_from_data(env, dataset.observations, dataset.actions)
    refs = references(env, support, horizon_of(dataset))
    states = env.decision_states()
    return {"env": env, "support": support, "mask": support[states], "states": states,
            "q_star": refs["q_star"][states], "q_bc": refs["q_bc"][states],
            "best": refs["support_optimal"], "coverage": refs["coverage"],
            "horizon": horizon_of(dataset)}


def run_errors(run_dir: Path, dataset, refs_at) -> dict[str, Any]:
    """Q errors against Q* and Q_bc, Q - Q*, and the greedy policy of the agent in ``run_dir``.

    ``refs_at(gamma)`` gives :func:`dataset_refs` at the agent's own gamma.
    """
    obs_dim = dataset.observations.reshape(len(dataset), -1).shape[1]
    agent = load_agent(run_dir, "cpu", (obs_dim, dataset.num_actions))
    ckpt = load_checkpoint(run_dir / CHECKPOINT)  # the update and gamma it trained to
    gamma = float(ckpt["config"].get("gamma", 0.99))
    refs = refs_at(gamma)
    env, states = refs["env"], refs["states"]
    q = agent.q_values(env.state_to_obs(states))
    q = q.detach().cpu().numpy() if hasattr(q, "detach") else np.asarray(q)
    q = np.asarray(q, dtype=np.float64).reshape(len(states), -1)
    actions = np.zeros(env.num_cells, dtype=np.int64)
    actions[states] = q.argmax(axis=1)
    errors = q_errors(q, refs["q_star"], refs["mask"])
    errors.update({f"bc_{k}": v for k, v in q_errors(q, refs["q_bc"], refs["mask"]).items()})
    return {"errors": errors, "diff": q - refs["q_star"], "update": ckpt["update"],
            "gamma": gamma, "actions": actions,
            "rollout": greedy_rollout(env, actions, refs["horizon"])}


def check_q_learners(algos: list[str]) -> None:
    """Refuse, before any training, an algorithm whose spec has no Q-values."""
    for algo in algos:
        if not spec(algo).has_q_values:
            raise InvalidInputError(
                f"qerror cannot score {algo}: it has no Q-values (its outputs are not action "
                f"values); pick Q-learners, e.g. --algos {','.join(DEFAULT_ALGOS)}"
            )


def algo_row(algo: str, seeds: list[int], paths: list[Path], results: list[dict[str, Any]],
             runs_dir: Path) -> dict[str, Any]:
    """One table row: each metric's mean, std and per-seed values, and the greedy rollouts."""
    row: dict[str, Any] = {"algo": algo, "seeds": seeds,
                           "num_updates": sorted({r["update"] for r in results}),
                           "runs": [p.relative_to(runs_dir).as_posix() for p in paths],
                           "greedy_outcome": [r["rollout"]["outcome"] for r in results],
                           "greedy_return": [r["rollout"]["return"] for r in results],
                           "reaches_goal": sum(r["rollout"]["outcome"] == "goal"
                                               for r in results)}
    for key in METRICS + BC_METRICS:
        vals = [r["errors"][key] for r in results if r["errors"][key] is not None]
        m, s = stats.mean_std(vals) if vals else (None, None)
        row[key] = {"mean": _r(m), "std": _r(s), "per_seed": [_r(v) for v in vals]}
    return row


def table_doc(dataset, refs: dict[str, Any], rows: list[dict[str, Any]], gammas: set[float]
              ) -> dict[str, Any]:
    mask, best = refs["mask"], refs["best"]
    return {
        "kind": KIND,
        "dataset": {"id": dataset.id, "sha256": dataset.sha256},
        "gamma": sorted(gammas),
        "pairs": {"in_dataset": int(mask.sum()), "out_of_dataset": int((~mask).sum()),
                  "total": int(mask.size)},
        "references": {
            "optimal_return": refs["env"].optimal_return(),
            "support_optimal_return": best["return"],
            "support_optimal_reaches_goal": best["reaches_goal"],
            "coverage": round(refs["coverage"], 4), "horizon": refs["horizon"],
        },
        "definitions": {
            "total": "sum over decision (state, action) pairs of |Q - Q*|",
            "over": "mean over pairs of Q - Q* (positive = overestimation)",
            "bc_*": "the same against Q_bc, the batch-constrained optimum (value iteration "
                    "through in-dataset pairs only)",
            "in/out": "pair occurs / does not occur in the dataset; total_in + total_out = total",
            "greedy_outcome": "the greedy policy of Q followed from the start on the exact "
                              "model: goal, wall (stays in place), loop, or time",
            "std": "sample std (ddof=1) over seeds",
        },
        "paper_table1": {a: {"total": t, "over": o} for a, (t, o) in PAPER_TABLE1.items()},
        "comparability": COMPARABILITY,
        "rows": rows,
    }


def _existing_runs(algo: str, dataset, seeds: list[int], runs_dir: Path) -> list[Path]:
    """The complete runs of ``algo`` x ``seeds``, or one line naming the first missing one."""
    paths = [run_path(runs_dir, dataset.id, algo, s) for s in seeds]
    for seed, path in zip(seeds, paths, strict=True):
        if not has_file(path, SUMMARY):
            raise InvalidInputError(
                f"no complete run of {algo} seed {seed} on {dataset.id} in {runs_dir}; "
                "train it with `offbench eval`, or drop --no-train to let qerror train it"
            )
    return paths


def plan_runs(algos: list[str], dataset, seeds: list[int], runs_dir: Path,
              overrides: dict[str, Any], train: bool, allow_mixed: bool):
    """The protocol missing runs train with; every refusal (mixed or clashing protocols,
    training into a committed folder, committed runs without checkpoints) before any
    training starts."""
    protocol = planned_protocol(existing_runs(runs_dir, dataset, algos, seeds), overrides,
                                dataset.id, allow_mixed, "qerror")
    root = committed_root(runs_dir)
    if not train or root is None:
        return protocol
    todo = {a: missing_seeds(a, dataset.id, seeds, runs_dir) for a in algos}
    check_can_train(runs_dir, [f"{a} seed {s}" for a in algos for s in todo[a]], "qerror")
    for algo in algos:
        for seed in seeds:
            if not has_file(run_path(runs_dir, dataset.id, algo, seed), CHECKPOINT):
                raise InvalidInputError(
                    f"qerror cannot score {algo} seed {seed} in {runs_dir}: committed runs "
                    f"(below {root}, which holds {MARKER}) keep no {CHECKPOINT}; drop --runs "
                    "to train your own into runs/ (the default)"
                )
    return protocol


def damaged_runs(runs_dir: Path, dataset, algos: list[str], seeds: list[int]
                 ) -> list[Excluded]:
    """The runs of ``algos`` x ``seeds`` that say they are complete but whose files the
    strict reader refuses: listed, never trained over nor scored."""
    if not runs_dir.is_dir():
        return []
    wanted = {run_path("", dataset.id, a, s).as_posix() for a in algos for s in seeds}
    index = scan_runs(runs_dir, expected_sha={dataset.id: dataset.sha256})
    return [e for e in index.excluded if e.damaged and e.path in wanted]


def score_algo(algo: str, dataset, seeds: list[int], runs_dir: Path,
               request: TrainRequest | None, refs_at, allow_mixed: bool = False
               ) -> tuple[list[dict[str, Any]], list[Path], list[Excluded]]:
    """(Q errors, run folders) of the seeds scored, and the runs whose checkpoint is
    damaged (left out, as a damaged run file is). ``request``: how the missing ones train
    (``None``: nothing trains)."""
    if request is not None:
        paths = ensure_runs(dataclasses.replace(request, seeds=tuple(seeds)), dataset,
                            need_checkpoint=True, allow_mixed=allow_mixed)
    else:
        paths = _existing_runs(algo, dataset, seeds, runs_dir)
    results, kept, excluded = [], [], []
    for seed, path in zip(seeds, paths, strict=True):
        try:
            results.append(run_errors(path, dataset, refs_at))
        except DamagedDataError as exc:
            excluded.append(Excluded(path.relative_to(runs_dir).as_posix(), dataset.id, algo,
                                     seed, str(exc), damaged=True))
            continue
        kept.append(path)
    return results, kept, excluded


def _score_all(algos: list[str], dataset, seeds: list[int], runs_dir: Path,
               excluded: list[Excluded], score) -> tuple[list, dict, dict, set]:
    """(rows, mean Q - Q* per algorithm, greedy policies, gammas) over the seeds whose runs
    are not damaged; ``score(algo, seeds)`` is :func:`score_algo`, and the runs it finds
    damaged are added to ``excluded``."""
    rows, diffs, policies, gammas = [], {}, {}, set()
    for algo in algos:
        bad = {e.path for e in excluded}
        mine = [s for s in seeds if run_path("", dataset.id, algo, s).as_posix() not in bad]
        results, paths, damaged = score(algo, mine)
        excluded += damaged
        if not results:
            continue
        mine = [s for s in mine if s not in {e.seed for e in damaged}]
        diffs[algo] = np.mean([r["diff"] for r in results], axis=0)
        gammas |= {r["gamma"] for r in results}
        rows.append(algo_row(algo, mine, paths, results, runs_dir))
        policies[algo] = {"actions": results[0]["actions"], "rollout": results[0]["rollout"],
                          "note": f" (seed {mine[0]}; {rows[-1]['reaches_goal']}/"
                                  f"{len(mine)} seeds reach the goal)"}
    return rows, diffs, policies, gammas


def run_qerror(
    algos: list[str],
    seeds: list[int],
    *,
    dataset_id: str = GRID_DATASET,
    runs_dir: str | Path = DEFAULT_RUNS,
    out: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    figure: bool = True,
    maps: bool = True,
    train: bool = True,
    quiet: bool = True,
    allow_mixed: bool = False,
) -> dict[str, Any]:
    """Train (or reuse) each algorithm x seed on a grid-world dataset and write Table 1.

    Writes ``<out>/<stem>-qerror.{md,csv,json}``, ``.png`` (heat maps of the mean Q - Q*
    per cell and action) and, with ``maps``, ``<stem>-coverage.png`` and
    ``<stem>-policy.png``; returns the JSON document. ``out`` defaults to
    ``<runs_dir>/leaderboard``. Bad arguments, a non-grid dataset, an unwritable ``out``
    and runs that are not like for like fail before any training.
    """
    if not algos or not seeds:
        raise InvalidInputError("qerror needs at least one algorithm (--algos) and one seed")
    check_q_learners(algos)
    runs_dir, out = Path(runs_dir), check_writable(tables_folder(runs_dir, out), keep=[runs_dir])
    per_algo = options_for(algos, dict(overrides or {}))
    dataset = load_dataset(dataset_id, download=dataset_id in catalog_entries())
    cache: dict[float, dict[str, Any]] = {}

    def refs_at(gamma: float) -> dict[str, Any]:
        if gamma not in cache:
            cache[gamma] = dataset_refs(dataset, gamma)
        return cache[gamma]

    refs = refs_at(0.99)  # fails early on a non-grid dataset
    excluded = damaged_runs(runs_dir, dataset, algos, seeds)
    protocol = plan_runs(algos, dataset, seeds, runs_dir, dict(overrides or {}), train,
                         allow_mixed)
    requests = {a: TrainRequest.build(a, dataset.id, seeds, runs_dir, per_algo[a],
                                      protocol=protocol, resume=True, quiet=quiet)
                if train else None for a in algos}
    rows, diffs, policies, gammas = _score_all(
        algos, dataset, seeds, runs_dir, excluded,
        lambda algo, mine: score_algo(algo, dataset, mine, runs_dir, requests[algo], refs_at,
                                      allow_mixed))
    if not rows:
        raise DamagedDataError(
            f"every run qerror would score is damaged, e.g. {excluded[0].path}: "
            f"{excluded[0].reason}; delete those folders to train them again")
    doc = table_doc(dataset, refs, rows, gammas)
    if excluded:  # said in the files only when there is something to say
        doc["excluded"] = [e.as_dict() for e in sorted(excluded, key=lambda e: e.path)]
    base = qerror_basename(dataset.id)
    files = {f"{base}.json": dump_json(doc), f"{base}.csv": render_csv(doc),
             f"{base}.md": render_markdown(doc, figure, maps)}
    if figure:
        files[f"{base}.png"] = heatmap_png(diffs, refs["env"], refs["mask"], dataset.id)
    if maps:
        files.update(map_files(dataset.id, refs, policies))
    with locked(out):
        for name, data in files.items():
            atomic_write(out / name, data)
    # where it went is not in the files, which stay portable
    return {"excluded": [], **doc, "out": str(out)}


def map_files(dataset_id: str, refs: dict[str, Any], policies: dict[str, Any]
              ) -> dict[str, bytes]:
    """The coverage map and the policy map, by file name."""
    env, best = refs["env"], refs["best"]
    return {
        f"{slug(dataset_id)}{COVERAGE_SUFFIX}": gridmaps.coverage_png(
            env, refs["support"], best["states"], dataset_id, best["return"]),
        f"{slug(dataset_id)}{POLICY_SUFFIX}": gridmaps.policy_png(
            env, policies, refs["support"], dataset_id),
    }


def _r(x: float | None) -> float | None:
    return None if x is None else round(float(x), 4)


def cell_text(m: dict[str, Any]) -> str:
    """One metric as the tables print it: mean ± std over seeds, or n/a."""
    if m["mean"] is None:
        return "n/a"
    return f"{m['mean']:.2f} ± {m['std']:.2f}" if m["std"] is not None else f"{m['mean']:.2f}"


def _error_table(doc: dict[str, Any], keys: tuple[str, ...]) -> list[str]:
    lines = ["| algorithm | seeds | updates | " + " | ".join(LABELS[k.removeprefix("bc_")] for k in keys)
             + " |", "| --- | --- | --- |" + " --- |" * len(keys)]
    for row in doc["rows"]:
        updates = ", ".join(map(str, row["num_updates"]))
        lines.append(f"| {row['algo']} | {len(row['seeds'])} | {updates} | "
                     + " | ".join(cell_text(row[k]) for k in keys) + " |")
    return lines + [""]


def _paper_table(doc: dict[str, Any]) -> list[str]:
    lines = ["| algorithm | paper: total error | paper: overestimation | offbench: total error "
             "vs Q* | offbench: overestimation vs Q* |", "| --- | --- | --- | --- | --- |"]
    ours = {row["algo"]: row for row in doc["rows"]}
    for algo in dict.fromkeys([*doc["paper_table1"], *ours]):
        paper, row = doc["paper_table1"].get(algo), ours.get(algo)
        cells = [f"{paper['total']:.1f}", f"{paper['over']:.2f}"] if paper else ["-", "-"]
        cells += [cell_text(row["total"]), cell_text(row["over"])] if row else ["-", "-"]
        lines.append(f"| {algo} | " + " | ".join(cells) + " |")
    return lines + ["", doc["comparability"], ""]


def render_markdown(doc: dict[str, Any], figure: bool = True, maps: bool = True) -> str:
    p, refs, did = doc["pairs"], doc["references"], doc["dataset"]["id"]
    lines = [
        f"# Grid-world Q error against exact Q* and Q_bc: `{did}`",
        "",
        "Generated by `offbench qerror`; do not edit by hand (the DIQL paper's Table 1).",
        "",
        f"- dataset sha256: `{doc['dataset']['sha256']}`; gamma = "
        f"{', '.join(map(str, doc['gamma']))}",
        f"- (state, action) pairs: {p['total']} ({p['in_dataset']} in the dataset, "
        f"{p['out_of_dataset']} out of it; coverage {refs['coverage']:.0%})",
        f"- optimal return {refs['optimal_return']:g}; support-optimal return (the best with "
        f"in-data actions only) {refs['support_optimal_return']:g}"
        f" ({'reaches' if refs['support_optimal_reaches_goal'] else 'does not reach'} the goal)",
        "- total error = sum over (state, action) of abs(Q - R); overestimation = mean of "
        "Q - R (positive: Q too high); in + out totals = total; mean ± std (ddof=1) over seeds",
        "- Q_bc: value iteration backing up only through in-dataset pairs, the fixed point "
        "of in-sample learning (IQL as tau -> 1, DIQL at alpha = 1); out of the data it is "
        "one backup of V_bc through the true transition",
        "",
        "## Against Q* (the true optimum)",
        "",
        *_error_table(doc, METRICS),
        "## Against Q_bc (the batch-constrained optimum)",
        "",
        *_error_table(doc, BC_METRICS),
        "## Greedy policy from the start (exact model)",
        "",
        "| algorithm | seeds reaching the goal | outcome per seed | return per seed |",
        "| --- | --- | --- | --- |",
    ]
    for row in doc["rows"]:
        lines.append(f"| {row['algo']} | {row['reaches_goal']}/{len(row['seeds'])} | "
                     f"{', '.join(row['greedy_outcome'])} | "
                     f"{', '.join(f'{x:g}' for x in row['greedy_return'])} |")
    lines += ["", "## Beside the paper's Table 1", "", *_paper_table(doc)]
    if figure:
        lines += [f"![Q - Q* heat map]({qerror_basename(did)}.png)", ""]
    if maps:
        lines += [f"![coverage]({slug(did)}{COVERAGE_SUFFIX}) "
                  f"![greedy policies]({slug(did)}{POLICY_SUFFIX})", ""]
    if doc.get("excluded"):
        lines += [*excluded_section(doc["excluded"]), ""]
    return "\n".join(lines)


def render_csv(doc: dict[str, Any]) -> str:
    keys = METRICS + BC_METRICS
    header = (["algo", "n_seeds"] + [f"{k}_{s}" for k in keys for s in ("mean", "std")]
              + ["reaches_goal"])
    lines = [",".join(header)]
    for row in doc["rows"]:
        cells = [row["algo"], str(len(row["seeds"]))]
        for k in keys:
            cells += ["" if row[k][s] is None else repr(row[k][s]) for s in ("mean", "std")]
        lines.append(",".join(cells + [str(row["reaches_goal"])]))
    return "\n".join(lines) + "\n"


def heatmap_png(diffs: dict[str, np.ndarray], env, mask: np.ndarray, dataset_id: str) -> bytes:
    """One row per algorithm, one panel per action: mean Q - Q* on the map.

    Walls and the goal are grey; a dot marks an out-of-dataset pair.
    """
    states = env.decision_states()
    names = ["up", "down", "left", "right"]
    vmax = max(float(np.abs(d).max()) for d in diffs.values()) or 1.0
    fig, axes = plt.subplots(len(diffs), 4, figsize=(12, 1.5 * len(diffs) + 1.2), dpi=100,
                             squeeze=False)
    image, cmap = None, plt.get_cmap("RdBu_r").with_extremes(bad="#bbbbbb")
    for i, (algo, diff) in enumerate(diffs.items()):
        for a in range(4):
            grid = np.full(env.num_cells, np.nan)
            grid[states] = diff[:, a]
            ax = axes[i, a]
            image = ax.imshow(grid.reshape(env.rows, env.cols), cmap=cmap, vmin=-vmax, vmax=vmax)
            out_states = states[~mask[:, a]]
            r, c = np.divmod(out_states, env.cols)
            ax.scatter(c, r, s=6, c="black", marker="o")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"action {names[a]}")
            if a == 0:
                ax.set_ylabel(algo)
    fig.suptitle(f"{dataset_id}: mean Q - Q* over seeds (dot = pair not in the dataset)")
    fig.colorbar(image, ax=axes, shrink=0.8, label="Q - Q*")
    return figure_png(fig)
