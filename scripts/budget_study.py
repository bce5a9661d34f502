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
from itertools import combinations
from pathlib import Path

import numpy as np

import offbench
from offbench.report import stats
from offbench.report.curves import seed_curves
from offbench.report.runs_index import scan_runs
from offbench.sweep.protocol import load_protocol

ALGOS = ["dql", "cql", "iql", "diql", "bc"]
DATASETS = ["offbench/cartpole/dqlrnd-v0", "offbench/mountaincar/dqlrnd-v0"]
PROTOCOL = "leaderboards/protocol.toml"  # the budget, cadence and smoothing checked


def report(runs: Path, dataset_id: str, budget: int, long: int, window: int) -> list[str]:
    at, smooth = {}, {}
    points = np.linspace(long / 6, long, 6).astype(int)
    index = scan_runs(runs)  # complete runs only, as the leaderboard reads them
    for algo in ALGOS:
        updates, smoothed, scores = seed_curves(index.select(dataset_id, algo), "normalized",
                                                window)
        at[algo] = [float(stats.iqm(scores[:, list(updates).index(u)])) for u in (budget, long)]
        mean = smoothed.mean(axis=0)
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
    datasets = args.datasets.split(",")
    proto = load_protocol(PROTOCOL)
    settings = proto.settings_for(ALGOS[0], datasets[0])
    budget, long = settings["num_updates"], settings["num_updates"] * args.factor
    if not args.report_only:
        for did in datasets:
            for algo in ALGOS:
                offbench.fit(algo, did, seeds=args.seeds, steps=long, out=args.runs,
                             eval_every=settings["eval_every"],
                             eval_episodes=settings["eval_episodes"], resume=True, quiet=True)
    for did in datasets:
        print("\n".join(report(args.runs, did, budget, long, proto.window)))


if __name__ == "__main__":
    main()
