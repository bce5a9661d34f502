"""The per-cell cost of `offbench sweep` outside training, for the local backend.

Runs many tiny cells (one seed, a few updates each, so overhead dominates) through the
library with 1 and 2 workers, and prints: worker start-up (the first, which also starts
the fork server, and the others), dataset load (a worker's first cell of a dataset
against its cached later ones), write-back (the driver's atomic writes of a cell's
files), the overhead inside a worker per cell (the cell's seconds minus its runs'
training + evaluation wall), and the driver's round trip per cell.

    python bench/sweep.py [--cells 12] [--updates 20] [--workers 1,2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

PROTOCOL = """\
runs = "runs"
algos = ["{algo}"]
datasets = ["offbench/cartpole/dqlrnd-v0", "offbench/gridworld/random-v0"]
seeds = "0-{last}"
cell_seeds = 1

[settings]
num_updates = {updates}
eval_every = {updates}
eval_episodes = 1
hidden = "32,32"
batch_size = 32
"""


def one_sweep(folder: Path, algo: str, cells: int, updates: int, workers: int) -> dict:
    from offbench.sweep import driver
    from offbench.sweep.local import LocalBackend
    from offbench.sweep.protocol import cells_of, load_protocol

    path = folder / "protocol.toml"
    path.write_text(PROTOCOL.format(algo=algo, last=cells // 2 - 1, updates=updates))
    proto = load_protocol(path)
    states = driver.plan(cells_of(proto), proto.runs)
    t0 = time.perf_counter()
    report = driver.run_plan(states, proto.runs, lambda: LocalBackend(workers), retries=0)
    report["total_s"] = time.perf_counter() - t0
    return report


def summarize(report: dict, workers: int) -> dict[str, float]:
    cells = [c for c in report["cells"] if c["status"] == "done"]
    loads = [c["load_s"] for c in cells]
    first_loads = [x for x in loads if x > 0]
    inside = [c["seconds"] - c["train_s"] for c in cells]
    work = sum(c["seconds"] for c in cells)
    startup = report["worker_startup_s"]
    return {
        "workers": workers, "cells": len(cells),
        "startup_first_s": startup[0] if startup else float("nan"),
        "startup_other_s": statistics.median(startup[1:]) if len(startup) > 1 else float("nan"),
        "load_first_s": statistics.median(first_loads) if first_loads else 0.0,
        "loads_paid": len(first_loads),
        "write_back_ms": 1000 * statistics.median(c["write_s"] for c in cells),
        "in_worker_overhead_ms": 1000 * statistics.median(inside),
        "driver_round_trip_ms": 1000 * max(0.0, report["wall_s"] * workers - work
                                           - sum(startup)) / len(cells),
        "train_ms": 1000 * statistics.median(c["train_s"] for c in cells),
        "wall_s": report["wall_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=12, help="cells per sweep (even)")
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--algo", default="dql")
    parser.add_argument("--workers", default="1,2")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="offbench-bench-sweep-"))
    os.environ.setdefault("OFFBENCH_HOME", str(tmp / "home"))
    rows = []
    for w in [int(x) for x in args.workers.split(",")]:
        folder = tmp / f"w{w}"
        folder.mkdir()
        rows.append(summarize(one_sweep(folder, args.algo, args.cells, args.updates, w), w))
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |")
    print("|" + " --- |" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k])
                                for k in keys) + " |")
    print("worker start-up: from process start to ready (the first also starts the fork "
          "server and imports torch there); load: a worker's first cell on a dataset "
          "(later cells hit its cache); write-back: the driver's atomic writes per cell; "
          "in-worker overhead: a cell's seconds minus its training + evaluation wall; "
          "driver round trip: worker-seconds neither starting up nor in a cell, per cell")


if __name__ == "__main__":
    main()
