#!/usr/bin/env python
"""Regenerate every committed result: runs, the grid-world Q-error table, the leaderboards.

    python scripts/make_leaderboards.py            # the committed protocol (about 32 min on 2 cores)
    python scripts/make_leaderboards.py --smoke    # a tiny budget, to check the pipeline
    python scripts/make_leaderboards.py --datasets grid   # only the grid-world part

Run it from the repository root (the default paths are relative to it).

One fixed protocol (the constants below) for every algorithm on every standard ``dqlrnd``
dataset, and one for the grid world (``GRID_*``, measured, see below), through the same
commands a user types:

    offbench eval --algo A --dataset D --seeds 0-4 --steps N ... --out leaderboards/runs --resume
    offbench qerror --algo dql,cql,iql,diql --seeds 0-4 --dataset G ...  (reuses G's runs)
    offbench leaderboard build --runs leaderboards/runs --out leaderboards [--dataset D ...]

``--datasets`` regenerates only the named datasets (``grid`` stands for every current
grid-world dataset, ``dqlrnd`` for the standard dqlrnd ones); the leaderboard build then
rewrites only their tables (and the README summary).

The output folder is marked as the committed leaderboard (``COMMITTED.md``, see
``offbench.report.folders``): from then on offbench writes tables there only when
``--out`` names it, as every command below does, and never trains report runs into it.

``--resume`` makes the script restartable: complete runs are kept, interrupted ones
continue from their last checkpoint. It prints the wall time of the whole regeneration.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time

from offbench.agents import builtin_names, spec
from offbench.report.folders import mark_committed

# ---- the protocol of the committed leaderboards ------------------------------------
ALGOS = builtin_names()  # dql, cql, iql, diql, bc: every built-in, in the specs' order
SEEDS = "0-4"
NUM_UPDATES = 10_000
EVAL_EVERY = 500
EVAL_EPISODES = 10
WINDOW = 5  # moving average over evaluations in the curves
# The grid world: every pair of full-v1 is in the data, so a sound method must approach Q*
# there; GRID_PROTOCOL_NOTE records the measurement that chose this budget.
GRID_NUM_UPDATES = 10_000
GRID_EVAL_EVERY = 500
GRID_EVAL_EPISODES = 1  # the grid world and a greedy policy are deterministic
GRID_SETS = ["target_update=polyak"]
GRID_PROTOCOL_NOTE = (
    "Measured once (2026-12-14, seed 0, default agents: 2x256, batch 256, lr 3e-4, gamma "
    "0.99) on offbench/gridworld/full-v1: total |Q - Q*| over the 88 decision pairs every "
    "2000 updates to 20000. DQL, Polyak tau 0.005: 208, 7.0, 0.1, 1.6, 0.0, 1.2, 0.0, 0.1, "
    "0.1, 1.2 (converged by 6000). DQL, hard copy every 250: 274, 10.3, 0.2, 0.0, ... 0.7 "
    "(by 6000). DQL, hard copy every 1000: 676, 517, 378, 269, 176, 100, 40, 4.3, 0.0, 0.0 "
    "(only by 16000). So: Polyak targets and 10000 updates, 1.7x the measured convergence. "
    "IQL (expectile 0.7, Polyak): 298, 508, 961, 1266, 1480, 1602, 1715, 1766, 1746, 1782: "
    "it does not approach Q* even with every pair in the data, because its V is the "
    "0.7-expectile of Q over the data's actions, not their max; a finding about IQL at "
    "tau = 0.7, not a budget too small. DIQL (Polyak): 202, 27.7, 6.2, 31.1, 17.8, 16.7, "
    "15.6, 19.6, 19.9, 22.8 (near Q*, flat from 6000). CQL (Polyak): 252, 243, 369, 388, "
    "390, 383, 382, 385, 384, 383 (flat from 6000 at its conservative fixed point). Every "
    "method has settled by 10000 updates."
)
GRID_FALLBACK = ["offbench/gridworld/partial-v1", "offbench/gridworld/full-v1",
                 "offbench/gridworld/narrow-v1"]
FALLBACK_DQLRND = ["offbench/cartpole/dqlrnd-v0", "offbench/mountaincar/dqlrnd-v0",
                   "offbench/acrobot/dqlrnd-v0"]
RUNS = "leaderboards/runs"
OUT = "leaderboards"

# ---- the smoke budget (checks the pipeline end to end in about a minute) ----------
SMOKE = {"seeds": "0", "steps": 40, "eval_every": 20, "eval_episodes": 2,
         "sets": ["hidden=32,32", "batch_size=32", "rnd_updates=20", "rnd_hidden=32"]}


def standard_dqlrnd() -> list[str]:
    """Every standard dataset collected by the DQN + RND explorer, from the catalog."""
    from offbench.data import catalog_entries

    ids = sorted(d for d in catalog_entries() if d.rsplit("/", 1)[-1].startswith("dqlrnd-"))
    return ids or FALLBACK_DQLRND


def grid_datasets() -> list[str]:
    """Every current (not superseded) grid-world dataset of the catalog."""
    from offbench.data import catalog_entries

    ids = sorted(d for d, e in catalog_entries().items()
                 if "GridWorld" in e.get("env_id", "") and "superseded_by" not in e)
    return ids or GRID_FALLBACK


def is_grid(dataset_id: str, named: list[str]) -> bool:
    from offbench.data import catalog_entries

    entry = catalog_entries().get(dataset_id) or {}
    return dataset_id in named or "GridWorld" in entry.get("env_id", "")


def expand(names: list[str]) -> list[str]:
    """``grid`` and ``dqlrnd`` stand for their dataset lists; other names are ids."""
    out: list[str] = []
    for name in names:
        ids = {"grid": grid_datasets, "dqlrnd": standard_dqlrnd}.get(name, lambda n=name: [n])()
        out += [d for d in ids if d not in out]
    return out


def run(cmd: list[str]) -> None:
    print("+", shlex.join(cmd), flush=True)
    code = subprocess.run(cmd).returncode
    if code != 0:
        print(f"failed (exit {code}): {shlex.join(cmd)}", file=sys.stderr)
        sys.exit(code)


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny budget, one seed")
    parser.add_argument("--runs", default=RUNS, help=f"run directories (default {RUNS})")
    parser.add_argument("--out", default=OUT, help=f"leaderboard folder (default {OUT})")
    parser.add_argument("--datasets", nargs="*", default=None,
                        help="only these datasets (ids, or 'grid' / 'dqlrnd' for those "
                             "lists; default: every standard dqlrnd and grid-world dataset)")
    parser.add_argument("--grid-dataset", action="append", default=None,
                        help="also this grid-world dataset (repeatable)")
    parser.add_argument("--algos", default=",".join(ALGOS), help="comma-separated algorithms")
    return parser.parse_args(argv)


def protocols(smoke: bool) -> tuple[list[str], list[str], list[str], list[str]]:
    """(protocol flags, agent sets) for the gym datasets, then for the grid world."""
    if smoke:
        flags = ["--seeds", SMOKE["seeds"], "--steps", str(SMOKE["steps"]), "--eval-every",
                 str(SMOKE["eval_every"]), "--eval-episodes", str(SMOKE["eval_episodes"])]
        return flags, SMOKE["sets"], flags, SMOKE["sets"]
    gym_flags = ["--seeds", SEEDS, "--steps", str(NUM_UPDATES), "--eval-every", str(EVAL_EVERY),
                 "--eval-episodes", str(EVAL_EPISODES)]
    grid_flags = ["--seeds", SEEDS, "--steps", str(GRID_NUM_UPDATES), "--eval-every",
                  str(GRID_EVAL_EVERY), "--eval-episodes", str(GRID_EVAL_EPISODES)]
    return gym_flags, [], grid_flags, GRID_SETS


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    gym_flags, gym_sets, grid_flags, grid_sets = protocols(args.smoke)
    algos = [a for a in args.algos.split(",") if a]
    named_grid = args.grid_dataset or []
    if args.datasets is None:
        datasets = standard_dqlrnd() + (named_grid or grid_datasets())
    else:
        datasets = expand(args.datasets)
        datasets += [d for d in named_grid if d not in datasets]
    offbench = [sys.executable, "-m", "offbench.cli"]

    started = time.perf_counter()
    mark_committed(args.out)  # the standard build's output is the committed leaderboard
    for dataset in datasets:
        grid = is_grid(dataset, named_grid)
        flags, sets = (grid_flags, grid_sets) if grid else (gym_flags, gym_sets)
        for algo in algos:
            own = [s for s in sets if _applies(s, algo)]
            run(offbench + ["eval", "--algo", algo, "--dataset", dataset, *flags,
                            "--out", args.runs, "--resume", "--quiet",
                            *[x for s in own for x in ("--set", s)]])
        q_algos = [a for a in algos if spec(a).has_q_values]  # BC has no Q values
        if grid and q_algos:
            own = [s for s in sets if any(_applies(s, a) for a in q_algos)]
            run(offbench + ["qerror", "--algo", ",".join(q_algos), "--dataset", dataset,
                            *flags, "--runs", args.runs, "--out", args.out,
                            *[x for s in own for x in ("--set", s)]])
    only = [] if args.datasets is None else [x for d in datasets for x in ("--dataset", d)]
    run(offbench + ["leaderboard", "build", "--runs", args.runs, "--out", args.out,
                    "--window", str(WINDOW), *only])
    print(f"regenerated {args.out}/ in {time.perf_counter() - started:.0f} s wall time")
    return 0


def _applies(setting: str, algo: str) -> bool:
    """Whether ``algo``'s config has the option of a ``key=value`` setting."""
    from offbench.agents import config_class, config_options, get_algo

    key = setting.split("=", 1)[0]
    return key in {o["name"] for o in config_options(config_class(get_algo(algo)))}


if __name__ == "__main__":
    sys.exit(main())
