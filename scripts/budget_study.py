"""The leaderboard's budget check: train longer than the protocol and compare rankings.

Runs every algorithm for ``--factor`` times the protocol's updates (3x by default) on a few
datasets (resumable: complete runs are kept), then prints, per dataset, each algorithm's
IQM of the normalized score at the protocol's budget and at the longer one, both rankings,
the pairs that swap, and the smoothed mean curve at six points, to see where it flattens.
The score at the protocol's budget is the long run's own evaluation at that update: with a
constant learning rate and seeded sampling the first updates of a long run are those of a
short one.

    python scripts/budget_study.py --runs scratch/budget-runs \\
        --datasets offbench/cartpole/dqlrnd-v0,offbench/mountaincar/dqlrnd-v0
    python scripts/budget_study.py --runs scratch/budget-runs --report-only
"""

from __future__ import annotations

import argparse
import json
from itertools import combinations
from pathlib import Path

import numpy as np

import offbench
from offbench.report import stats
from offbench.report.runs_index import algo_folder, dataset_folder

ALGOS = ["dql", "cql", "iql", "diql", "bc"]
DATASETS = ["offbench/cartpole/dqlrnd-v0", "offbench/mountaincar/dqlrnd-v0"]
BUDGET, EVAL_EVERY, EPISODES, WINDOW = 10_000, 500, 10, 5  # leaderboards/protocol.toml


def curves(runs: Path, dataset_id: str, algo: str) -> tuple[np.ndarray, np.ndarray]:
    """(updates, normalized score per seed x evaluation) of one algorithm's runs."""
    root = runs / dataset_folder(dataset_id) / algo_folder(algo)
    per_seed = []
    for seed_dir in sorted(root.glob("seed*")):
        lines = (seed_dir / "evals.jsonl").read_text().splitlines()
        per_seed.append([json.loads(line) for line in lines if line.strip()])
    length = min(len(s) for s in per_seed)
    updates = np.array([e["update"] for e in per_seed[0][:length]])
    scores = np.array([[e["normalized"] for e in s[:length]] for s in per_seed])
    return updates, scores


def report(runs: Path, dataset_id: str, budget: int, long: int) -> list[str]:
    at, smooth = {}, {}
    points = np.linspace(long / 6, long, 6).astype(int)
    for algo in ALGOS:
        updates, scores = curves(runs, dataset_id, algo)
        at[algo] = [float(stats.iqm(scores[:, list(updates).index(u)])) for u in (budget, long)]
        mean = np.mean([stats.centred_moving_average(s, WINDOW) for s in scores], axis=0)
        smooth[algo] = [float(mean[list(updates).index(p)]) for p in points]
    short_rank = sorted(ALGOS, key=lambda a: -at[a][0])
    long_rank = sorted(ALGOS, key=lambda a: -at[a][1])
    swaps = [f"{a}/{b}" for a, b in combinations(ALGOS, 2)
             if (at[a][0] - at[b][0]) * (at[a][1] - at[b][1]) < 0]
    n = scores.shape[0]
    lines = [f"## {dataset_id} ({n} seeds)", "",
             f"| algorithm | IQM at {budget} | IQM at {long} | smoothed mean at "
             + ", ".join(str(p) for p in points) + " |", "| --- | --- | --- | --- |"]
    lines += [f"| {a} | {at[a][0]:.1f} | {at[a][1]:.1f} | "
              + ", ".join(f"{v:.1f}" for v in smooth[a]) + " |" for a in ALGOS]
    lines += ["", f"ranking at {budget}: {' > '.join(short_rank)}",
              f"ranking at {long}: {' > '.join(long_rank)}",
              f"pairs that swap: {', '.join(swaps) or 'none'} ({len(swaps)} of 10)", ""]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("scratch/budget-runs"))
    parser.add_argument("--datasets", default=",".join(DATASETS))
    parser.add_argument("--seeds", default="0-2")
    parser.add_argument("--factor", type=int, default=3)
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    long = BUDGET * args.factor
    datasets = args.datasets.split(",")
    if not args.report_only:
        for did in datasets:
            for algo in ALGOS:
                offbench.fit(algo, did, seeds=args.seeds, steps=long, out=args.runs,
                             eval_every=EVAL_EVERY, eval_episodes=EPISODES, resume=True,
                             quiet=True)
    for did in datasets:
        print("\n".join(report(args.runs, did, BUDGET, long)))


if __name__ == "__main__":
    main()
