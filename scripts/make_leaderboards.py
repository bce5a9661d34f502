#!/usr/bin/env python
"""Regenerate every committed result: runs, the grid-world Q-error table, the leaderboards.

    python scripts/make_leaderboards.py            # the committed protocol (about 32 min on 2 cores)
    python scripts/make_leaderboards.py --smoke    # a tiny budget, to check the pipeline

Run it from the repository root (the default paths are relative to it).

One fixed protocol (the constants below) for every algorithm on every standard ``dqlrnd``
dataset and the grid world, through the same commands a user types:

    offbench eval --algo A --dataset D --seeds 0-4 --steps N ... --out leaderboards/runs --resume
    offbench qerror --algo dql,cql,iql,diql --seeds 0-4 ...  (reuses the grid-world runs)
    offbench leaderboard build --runs leaderboards/runs --out leaderboards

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
from offbench.report import GRID_DATASET

# ---- the protocol of the committed leaderboards ------------------------------------
ALGOS = builtin_names()  # dql, cql, iql, diql, bc: every built-in, in the specs' order
SEEDS = "0-4"
NUM_UPDATES = 10_000
EVAL_EVERY = 500
EVAL_EPISODES = 10
WINDOW = 5  # moving average over evaluations in the curves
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


def run(cmd: list[str]) -> None:
    print("+", shlex.join(cmd), flush=True)
    code = subprocess.run(cmd).returncode
    if code != 0:
        print(f"failed (exit {code}): {shlex.join(cmd)}", file=sys.stderr)
        sys.exit(code)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny budget, one seed")
    parser.add_argument("--runs", default=RUNS, help=f"run directories (default {RUNS})")
    parser.add_argument("--out", default=OUT, help=f"leaderboard folder (default {OUT})")
    parser.add_argument("--datasets", nargs="*", default=None,
                        help="override the dataset list (default: standard dqlrnd datasets)")
    parser.add_argument("--grid-dataset", default=GRID_DATASET, help="grid-world dataset id")
    parser.add_argument("--algos", default=",".join(ALGOS), help="comma-separated algorithms")
    args = parser.parse_args(argv)

    seeds, steps, every, episodes, sets = SEEDS, NUM_UPDATES, EVAL_EVERY, EVAL_EPISODES, []
    if args.smoke:
        seeds, steps, every, episodes, sets = (SMOKE["seeds"], SMOKE["steps"],
                                               SMOKE["eval_every"], SMOKE["eval_episodes"],
                                               SMOKE["sets"])
    algos = [a for a in args.algos.split(",") if a]
    datasets = (args.datasets if args.datasets is not None else standard_dqlrnd())
    datasets = datasets + ([args.grid_dataset] if args.grid_dataset not in datasets else [])
    offbench = [sys.executable, "-m", "offbench.cli"]
    protocol = ["--seeds", seeds, "--steps", str(steps), "--eval-every", str(every),
                "--eval-episodes", str(episodes)]

    started = time.perf_counter()
    for dataset in datasets:
        for algo in algos:
            own = [s for s in sets if _applies(s, algo)]
            run(offbench + ["eval", "--algo", algo, "--dataset", dataset, *protocol,
                            "--out", args.runs, "--resume", "--quiet",
                            *[x for s in own for x in ("--set", s)]])
    q_algos = [a for a in algos if spec(a).has_q_values]  # BC has no Q values
    if q_algos:
        own = [s for s in sets if any(_applies(s, a) for a in q_algos)]
        run(offbench + ["qerror", "--algo", ",".join(q_algos), "--dataset", args.grid_dataset,
                        *protocol, "--runs", args.runs, "--out", args.out,
                        *[x for s in own for x in ("--set", s)]])
    run(offbench + ["leaderboard", "build", "--runs", args.runs, "--out", args.out,
                    "--window", str(WINDOW)])
    print(f"regenerated {args.out}/ in {time.perf_counter() - started:.0f} s wall time")
    return 0


def _applies(setting: str, algo: str) -> bool:
    """Whether ``algo``'s config has the option of a ``key=value`` setting."""
    from offbench.agents import config_class, config_options, get_algo

    key = setting.split("=", 1)[0]
    return key in {o["name"] for o in config_options(config_class(get_algo(algo)))}


if __name__ == "__main__":
    sys.exit(main())
