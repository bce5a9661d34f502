"""Grid-world Q error against exact Q* (the DIQL paper's Table 1) and its heat map.

For a trained agent, over every (state, action) of the grid's decision states:

    total error     = sum_{s,a} |Q(s, a) - Q*(s, a)|
    overestimation  = mean_{s,a} (Q(s, a) - Q*(s, a))

each also restricted to in-dataset pairs (the pair occurs in the training data) and
out-of-dataset pairs. The in and out totals add up to the total; the in and out means
are means over their own pairs. Q* comes from value iteration with the agent's gamma.
Agents are trained by the library's ``run_seeds`` (the same run directories as
``offbench eval``); an existing complete run is reused, not retrained. Only algorithms
whose spec says ``has_q_values`` can be scored (BC's outputs are policy logits).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from offbench.agents import builtin_names, spec
from offbench.errors import InvalidInputError
from offbench.fs import atomic_write
from offbench.report import GRID_DATASET, stats
from offbench.report.leaderboard import check_writable, dump_json, locked

# The built-in algorithms with Q-values, as their specs say (dql, cql, iql, diql).
DEFAULT_ALGOS = tuple(name for name in builtin_names() if spec(name).has_q_values)
BASENAME = "gridworld-qerror"
KIND = "offbench-qerror/1"
METRICS = ("total", "total_in", "total_out", "over", "over_in", "over_out")
LABELS = {
    "total": "total error", "total_in": "total error, in-dataset",
    "total_out": "total error, out-of-dataset", "over": "overestimation",
    "over_in": "overestimation, in-dataset", "over_out": "overestimation, out-of-dataset",
}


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
    import gymnasium as gym

    from offbench.envs.evaluate import env_id_of
    from offbench.envs.gridworld import GridWorldEnv

    env_id = env_id_of(dataset)
    kwargs: dict[str, Any] = {}
    spec = dataset.metadata.get("env_spec")
    if spec:
        try:
            kwargs = dict((json.loads(spec) if isinstance(spec, str) else spec).get("kwargs") or {})
        except (ValueError, TypeError, AttributeError):
            kwargs = {}
    inner = gym.make(env_id, **kwargs).unwrapped
    if not isinstance(inner, GridWorldEnv):
        raise InvalidInputError(
            f"dataset {dataset.id} is from {env_id}, not a grid world; qerror needs exact Q*: "
            f"use --dataset {GRID_DATASET} or another grid-world dataset"
        )
    return GridWorldEnv(layout=inner.layout, step_reward=inner.step_reward,
                        goal_reward=inner.goal_reward, gamma=gamma)


def in_dataset_mask(dataset, env) -> np.ndarray:
    """(decision states, actions) bool: which pairs occur in the dataset."""
    states = env.obs_to_state(dataset.observations.reshape(len(dataset), -1))
    seen = np.zeros((env.num_cells, env.action_space.n), dtype=bool)
    seen[np.atleast_1d(states), dataset.actions] = True
    return seen[env.decision_states()]


def agent_from_run(run_dir: Path, obs_dim: int, num_actions: int):
    """Rebuild the agent a run saved in its final checkpoint, on the CPU."""
    from offbench.agents import config_class, config_options, get_algo, make_config
    from offbench.train import runs

    ckpt = runs.load_checkpoint(run_dir / runs.CHECKPOINT)
    cls = get_algo(ckpt["algo"])
    # Fields a newer config dropped (the run protocol moved out) are not the agent's.
    known = {o["name"] for o in config_options(config_class(cls))}
    saved = {k: v for k, v in ckpt["config"].items() if k in known}
    agent = cls(make_config(cls, {**saved, "device": "cpu"}), obs_dim, num_actions)
    agent.load_state_dict(ckpt["agent"])
    return agent, ckpt


def run_errors(run_dir: Path, dataset, mask: np.ndarray) -> dict[str, Any]:
    """Q errors and Q - Q* of the agent saved in ``run_dir``."""
    obs_dim = dataset.observations.reshape(len(dataset), -1).shape[1]
    agent, ckpt = agent_from_run(run_dir, obs_dim, dataset.num_actions)
    gamma = float(ckpt["config"].get("gamma", 0.99))
    env = grid_env(dataset, gamma)  # Q* at the gamma this agent was trained with
    states = env.decision_states()
    q = agent.q_values(env.state_to_obs(states))
    q = q.detach().cpu().numpy() if hasattr(q, "detach") else np.asarray(q)
    q_star = env.q_star()[states]
    return {"errors": q_errors(q, q_star, mask), "diff": q - q_star, "update": ckpt["update"],
            "gamma": gamma}


def check_q_learners(algos: list[str]) -> None:
    """Refuse, before any training, an algorithm whose spec has no Q-values."""
    for algo in algos:
        if not spec(algo).has_q_values:
            raise InvalidInputError(
                f"qerror cannot score {algo}: it has no Q-values (its outputs are not action "
                f"values); pick Q-learners, e.g. --algo {','.join(DEFAULT_ALGOS)}"
            )


def algo_row(algo: str, seeds: list[int], paths: list[Path], results: list[dict[str, Any]],
             runs_dir: Path) -> dict[str, Any]:
    """One table row: each metric's mean, std and per-seed values over the seeds."""
    row: dict[str, Any] = {"algo": algo, "seeds": seeds,
                           "num_updates": sorted({r["update"] for r in results}),
                           "runs": [p.relative_to(runs_dir).as_posix() for p in paths]}
    for key in METRICS:
        vals = [r["errors"][key] for r in results if r["errors"][key] is not None]
        m, s = stats.mean_std(vals) if vals else (None, None)
        row[key] = {"mean": _r(m), "std": _r(s), "per_seed": [_r(v) for v in vals]}
    return row


def table_doc(dataset, mask: np.ndarray, rows: list[dict[str, Any]], gammas: set[float]
              ) -> dict[str, Any]:
    return {
        "kind": KIND,
        "dataset": {"id": dataset.id, "sha256": dataset.sha256},
        "gamma": sorted(gammas),
        "pairs": {"in_dataset": int(mask.sum()), "out_of_dataset": int((~mask).sum()),
                  "total": int(mask.size)},
        "definitions": {
            "total": "sum over decision (state, action) pairs of |Q - Q*|",
            "over": "mean over pairs of Q - Q* (positive = overestimation)",
            "in/out": "pair occurs / does not occur in the dataset; total_in + total_out = total",
            "std": "sample std (ddof=1) over seeds",
        },
        "rows": rows,
    }


def run_qerror(
    algos: list[str],
    seeds: list[int],
    *,
    dataset_id: str = GRID_DATASET,
    runs_dir: str | Path = "leaderboards/runs",
    out: str | Path = "leaderboards",
    overrides: dict[str, Any] | None = None,
    figure: bool = True,
    quiet: bool = True,
) -> dict[str, Any]:
    """Train (or reuse) each algorithm x seed on a grid-world dataset and write Table 1.

    Writes ``<out>/gridworld-qerror.{md,csv,json}`` and ``.png`` (heat maps of the mean
    Q - Q* per cell and action); returns the JSON document. Bad arguments, a non-grid
    dataset and an unwritable ``out`` fail before any training.
    """
    from offbench.data import catalog_entries, load_dataset
    from offbench.train import ensure_runs, options_for

    if not algos or not seeds:
        raise InvalidInputError("qerror needs at least one --algo and one seed")
    check_q_learners(algos)
    runs_dir, out = Path(runs_dir), check_writable(Path(out))
    per_algo = options_for(algos, dict(overrides or {}))
    dataset = load_dataset(dataset_id, download=dataset_id in catalog_entries())
    env = grid_env(dataset, 0.99)  # fails early on a non-grid dataset
    mask = in_dataset_mask(dataset, env)
    rows, diffs, gammas = [], {}, set()
    for algo in algos:
        paths = ensure_runs(algo, dataset, seeds, runs_dir, per_algo[algo], quiet,
                            need_checkpoint=True)
        results = [run_errors(p, dataset, mask) for p in paths]
        diffs[algo] = np.mean([r["diff"] for r in results], axis=0)
        gammas |= {r["gamma"] for r in results}
        rows.append(algo_row(algo, seeds, paths, results, runs_dir))
    doc = table_doc(dataset, mask, rows, gammas)
    files = {"json": dump_json(doc), "csv": render_csv(doc), "md": render_markdown(doc)}
    if figure:
        files["png"] = heatmap_png(diffs, env, mask, dataset.id)
    with locked(out):
        for ext, data in files.items():
            atomic_write(out / f"{BASENAME}.{ext}", data)
    return doc


def _r(x: float | None) -> float | None:
    return None if x is None else round(float(x), 4)


def _cell(m: dict[str, Any]) -> str:
    if m["mean"] is None:
        return "n/a"
    return f"{m['mean']:.2f} ± {m['std']:.2f}" if m["std"] is not None else f"{m['mean']:.2f}"


def render_markdown(doc: dict[str, Any]) -> str:
    p = doc["pairs"]
    lines = [
        f"# Grid-world Q error against exact Q*: `{doc['dataset']['id']}`",
        "",
        "Generated by `offbench qerror`; do not edit by hand (the DIQL paper's Table 1).",
        "",
        f"- dataset sha256: `{doc['dataset']['sha256']}`; gamma = "
        f"{', '.join(map(str, doc['gamma']))}",
        f"- (state, action) pairs: {p['total']} ({p['in_dataset']} in the dataset, "
        f"{p['out_of_dataset']} out of it)",
        "- total error = sum over (state, action) of abs(Q - Q*); overestimation = mean of "
        "Q - Q* (positive: Q too high); in + out totals = total; mean ± std (ddof=1) over seeds",
        "",
        "| algorithm | seeds | updates | " + " | ".join(LABELS[k] for k in METRICS) + " |",
        "| --- | --- | --- |" + " --- |" * len(METRICS),
    ]
    for row in doc["rows"]:
        updates = ", ".join(map(str, row["num_updates"]))
        lines.append(f"| {row['algo']} | {len(row['seeds'])} | {updates} | "
                     + " | ".join(_cell(row[k]) for k in METRICS) + " |")
    lines += ["", f"![Q - Q* heat map]({BASENAME}.png)", ""]
    return "\n".join(lines)


def render_csv(doc: dict[str, Any]) -> str:
    header = ["algo", "n_seeds"] + [f"{k}_{s}" for k in METRICS for s in ("mean", "std")]
    lines = [",".join(header)]
    for row in doc["rows"]:
        cells = [row["algo"], str(len(row["seeds"]))]
        for k in METRICS:
            cells += ["" if row[k][s] is None else repr(row[k][s]) for s in ("mean", "std")]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"


def heatmap_png(diffs: dict[str, np.ndarray], env, mask: np.ndarray, dataset_id: str) -> bytes:
    """One row per algorithm, one panel per action: mean Q - Q* on the map.

    Walls and the goal are grey; a dot marks an out-of-dataset pair.
    """
    from offbench.report.curves import figure_png, plt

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
