"""The earlier budget check, now one setting of scripts/budget_ladder.py.

3x the protocol's 10,000 updates, 3 seeds, on CartPole and MountainCar dqlrnd-v0, the
five algorithms, evaluated every 500 updates: the study that kept the committed budget
(leaderboards/protocol.toml). Extra flags go to the ladder (e.g. --report-only, --dry-run).

    python scripts/budget_study.py --runs scratch/budget-runs
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

LADDER = Path(__file__).resolve().parent / "budget_ladder.py"
ARGS = ["--algos", "dql,cql,iql,diql,bc", "--datasets",
        "offbench/cartpole/dqlrnd-v0,offbench/mountaincar/dqlrnd-v0", "--steps", "30000",
        "--eval-every", "500", "--points", "10000,30000", "--runs", "scratch/budget-runs",
        "--out", "scratch/budget-study", "--no-cost"]

if __name__ == "__main__":
    sys.argv = [str(LADDER), *ARGS, *sys.argv[1:]]  # later flags win: argparse keeps the last
    runpy.run_path(str(LADDER), run_name="__main__")
