"""Throughput and per-cell cost of `offbench sweep` on each backend, in one run.

1. Scaling: the same small protocol (2 algorithms x 2 datasets x 4 seeds, 2 seeds per
   cell, ``--updates`` updates) on each of ``--backends`` (default: the local backend
   with 1 and 2 workers, Ray with 2 CPUs): seed-updates/s of each.
2. Per-cell cost outside training: many trivially small cells (one seed, one update,
   one evaluation episode, so overhead is all there is) on each backend: worker start-up
   (the first local one also starts the fork server and imports torch there; a Ray
   actor's is process start + imports + set-up, from its creation), dataset load
   (local: a worker's first cell of a dataset; Ray: the driver's load + ``ray.put``, and
   an actor's fetch from the object store), write-back (the driver's atomic writes of a
   cell's files), the overhead inside a worker per cell (the cell's seconds minus its
   runs' training + evaluation wall), the driver's round trip per cell (slot-seconds
   neither starting up nor in a cell), and for Ray the task's submit-to-start latency and
   its result's return (actor end to the driver holding it).

    python bench/sweep.py                       # both parts, a few minutes on 2 quiet cores
    python bench/sweep.py --part cost --cells 40  # the per-cell costs only
    python bench/sweep.py --json out.json       # the numbers, for the README's cost model
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

DATASETS = '["offbench/cartpole/dqlrnd-v0", "offbench/gridworld/random-v0"]'
PROTOCOL = """\
runs = "runs"
algos = {algos}
datasets = {datasets}
seeds = "0-{last}"
cell_seeds = {cell_seeds}

[settings]
num_updates = {updates}
eval_every = {updates}
eval_episodes = {episodes}
hidden = "32,32"
batch_size = 32
"""


def make_backend(spec: str):
    """'local:2' or 'ray:2' -> a factory for the driver (Ray: the running instance)."""
    name, _, n = spec.partition(":")
    workers = int(n) if n else None
    if name == "ray":
        from offbench.sweep.ray import RayBackend

        return lambda: RayBackend(workers=workers)
    from offbench.sweep.local import LocalBackend

    return lambda: LocalBackend(workers)


def one_sweep(folder: Path, spec: str, **fmt) -> dict:
    from offbench.sweep import driver
    from offbench.sweep.protocol import cells_of, load_protocol

    folder.mkdir(parents=True)
    path = folder / "protocol.toml"
    path.write_text(PROTOCOL.format(datasets=DATASETS, **fmt))
    proto = load_protocol(path)
    states = driver.plan(cells_of(proto), proto.runs)
    t0 = time.perf_counter()
    report = driver.run_plan(states, proto.runs, make_backend(spec), retries=0)
    report["total_s"] = time.perf_counter() - t0
    failed = [c for c in report["cells"] if c["status"] != "done"]
    if failed:
        raise SystemExit(f"{spec}: {len(failed)} cell(s) failed, e.g. {failed[0]['error']}")
    return report


def scaling_row(report: dict, spec: str) -> dict:
    cells = report["cells"]
    return {"backend": spec, "cells": len(cells), "seed_updates": report["seed_updates"],
            "wall_s": report["wall_s"], "seed_updates_per_s": report["seed_updates_per_s"],
            "startup_s": max(report["worker_startup_s"] or [0.0]),
            "train_s_per_cell": statistics.median(c["train_s"] for c in cells)}


def cost_row(report: dict, spec: str) -> dict:
    cells = [c for c in report["cells"] if c["status"] == "done"]
    slots = int(spec.partition(":")[2] or 1)
    loads = [c["load_s"] for c in cells if c["load_s"] > 0]
    startup = report["worker_startup_s"]
    work = sum(c["seconds"] for c in cells)
    row = {
        "backend": spec, "cells": len(cells),
        "cells_per_s": len(cells) / report["wall_s"],
        # once the workers are up: what the scheduling, the worker and the driver allow
        "cells_per_s_started": len(cells) / max(1e-9, report["wall_s"] - max(startup or [0])),
        "startup_first_s": startup[0] if startup else float("nan"),
        "startup_other_s": statistics.median(startup[1:]) if len(startup) > 1 else float("nan"),
        "load_first_s": statistics.median(loads) if loads else 0.0,
        "loads_paid": len(loads),
        "write_back_ms": 1000 * statistics.median(c["write_s"] for c in cells),
        "in_worker_overhead_ms": 1000 * statistics.median(c["seconds"] - c["train_s"]
                                                          for c in cells),
        "driver_round_trip_ms": 1000 * max(0.0, report["wall_s"] * slots - work
                                           - sum(startup)) / len(cells),
        "train_ms": 1000 * statistics.median(c["train_s"] for c in cells),
    }
    costs = report.get("backend_costs") or {}
    if costs:  # Ray's own: medians per cell, and the dataset puts
        row.update({"submit_to_start_ms": 1000 * costs["submit_to_start_s"],
                    "return_ms": 1000 * costs["return_s"],
                    "put_s_per_dataset": costs["put_s"],
                    "fetch_s_per_dataset": statistics.median(loads) if loads else 0.0})
    return row


def table(rows: list[dict]) -> str:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(keys) + " |", "|" + " --- |" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k, "")) for k in keys) + " |")
    return "\n".join(lines)


def _fmt(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def start_ray(specs: list[str]) -> float:
    """One local Ray instance for every Ray run (its start-up reported on its own)."""
    cpus = max((int(s.partition(":")[2] or 2) for s in specs if s.startswith("ray")),
               default=0)
    if not cpus:
        return 0.0
    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False,
             logging_level="ERROR")
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", default="local:1,local:2,ray:2")
    parser.add_argument("--part", choices=("both", "scaling", "cost"), default="both")
    parser.add_argument("--updates", type=int, default=1000, help="scaling: updates per run")
    parser.add_argument("--cells", type=int, default=24, help="cost: tiny cells (even)")
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args()
    specs = [s.strip() for s in args.backends.split(",") if s.strip()]
    tmp = Path(tempfile.mkdtemp(prefix="offbench-bench-sweep-"))
    os.environ.setdefault("OFFBENCH_HOME", str(tmp / "home"))
    out: dict = {"ray_init_s": start_ray(specs), "backends": specs}
    if args.part in ("both", "scaling"):
        out["scaling"] = [scaling_row(one_sweep(
            tmp / f"scale-{s.replace(':', '')}", s, algos='["dql", "bc"]', last=3,
            cell_seeds=2, updates=args.updates, episodes=2), s) for s in specs]
        print(f"## scaling: 2 algorithms x 2 datasets x 4 seeds (2 per cell) x "
              f"{args.updates} updates\n\n{table(out['scaling'])}\n")
    if args.part in ("both", "cost"):
        out["cost"] = [cost_row(one_sweep(
            tmp / f"cost-{s.replace(':', '')}", s, algos='["dql"]', last=args.cells // 2 - 1,
            cell_seeds=1, updates=1, episodes=1), s) for s in specs]
        print(f"## per-cell cost: {args.cells} cells of 1 seed x 1 update\n\n"
              f"{table(out['cost'])}\n")
    print(f"Ray instance start-up (ray.init, once per sweep): {out['ray_init_s']:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
