"""Short runs of every built-in algorithm, recorded and compared byte for byte.

    python scripts/check_same_runs.py record /tmp/runs-before   # on the old code
    python scripts/check_same_runs.py record /tmp/runs-after    # on the new code
    python scripts/check_same_runs.py compare /tmp/runs-before /tmp/runs-after

``record`` trains each algorithm three ways: seeds 0-1 stacked, seeds 0-1 one model
per seed, and seed 0 alone (200 updates, an evaluation every 100, 2 episodes, one
worker) with whatever ``offbench`` PYTHONPATH imports. ``compare`` checks that every
``metrics.jsonl`` and ``evals.jsonl`` is byte-identical in both trees (neither file holds
a wall-time field, so nothing is ignored) and exits 1 on the first difference.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ALGOS = ("dql", "cql", "iql", "diql", "bc", "bcq")
MODES = {"stacked": ("0-1", "on"), "unstacked": ("0-1", "off"), "single": ("0", "on")}
COMPARED = ("metrics.jsonl", "evals.jsonl")


def record(out: Path) -> None:
    for mode, (seeds, stack) in MODES.items():
        for algo in ALGOS:
            subprocess.run(
                [sys.executable, "-m", "offbench.cli", "eval", "--algo", algo, "--steps", "200",
                 "--eval-every", "100", "--eval-episodes", "2", "--seeds", seeds,
                 "--stack-seeds", stack, "--workers", "1", "--quiet", "--out",
                 str(out / mode)], check=True, stdout=subprocess.DEVNULL)


def compare(before: Path, after: Path) -> int:
    files = sorted(p.relative_to(before) for name in COMPARED for p in before.rglob(name))
    theirs = sorted(p.relative_to(after) for name in COMPARED for p in after.rglob(name))
    if files != theirs:
        print(f"different run files: {sorted(set(files) ^ set(theirs))}")
        return 1
    for rel in files:
        if (before / rel).read_bytes() != (after / rel).read_bytes():
            print(f"differs: {rel}")
            return 1
    runs = len({rel.parent for rel in files})
    print(f"{len(files)} files of {runs} runs byte-identical ({', '.join(COMPARED)}); "
          "nothing ignored")
    return 0


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "record":
        record(Path(argv[1]))
        return 0
    if len(argv) == 3 and argv[0] == "compare":
        return compare(Path(argv[1]), Path(argv[2]))
    print(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
