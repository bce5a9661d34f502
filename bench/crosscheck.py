"""What offbench's dql / cql / bcq learn against d3rlpy's DQN / DiscreteCQL / DiscreteBCQ.

    python bench/crosscheck.py [--algos bcq] [--seeds 3] [--updates 2000] [--target-every 500]
                               [--d3rlpy scratch/d3rlpy-venv/bin/python]

bench/e2e.py times each library as a user meets it, defaults and all; this compares the
scores they reach with every setting the same on both sides. The data: the arrays of
offbench/cartpole/dqlrnd-v0 (exported for d3rlpy, as bench/e2e.py does). The settings:
batch 256, 2x256 ReLU MLP, Adam lr 3e-4, gamma 0.99, Huber TD loss (d3rlpy's only one),
a hard target copy every ``--target-every`` updates (d3rlpy has no Polyak targets for
these; offbench runs ``--set target_update=hard``), CQL alpha 1, BCQ threshold 0.3 with a
logit penalty of 0.01 and an imitation net of its own (``BCQ`` in bench/d3rlpy_runner.py).
Both evaluate greedily every 500 updates with 10 episodes. Left different: d3rlpy's
DiscreteCQL picks its target action with the online net (Double DQN), offbench's cql with
the target net's max; the evaluation episodes' seeds.

A seed's score is the mean of its last three normalized evaluations (the final one alone
beside it). Prints per algorithm each side's seeds, their mean, and d3rlpy - offbench
with a 95% percentile bootstrap CI (seeds resampled on each side, 10,000 resamples, rng
seed 0). Each side runs as two one-thread processes, one side after the other. A figure,
never a test.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from e2e import DATASET, EPISODES, EVAL_EVERY, ROOT, THEIRS, offbench_cmd, prepare

from offbench.runs import read_jsonl, run_path

LAST = 3  # evaluations averaged into a seed's score


def ours(algo: str, seeds: int, updates: int, target_every: int, out: Path) -> list[list[float]]:
    """Each seed's normalized evaluations from one ``offbench eval`` command."""
    cmd = [*offbench_cmd(), "eval", "--algo", algo, "--dataset", DATASET,
           "--seeds", f"0-{seeds - 1}", "--steps", str(updates), "--eval-every",
           str(EVAL_EVERY), "--eval-episodes", str(EPISODES), "--set", "huber=true",
           "--set", "target_update=hard", "--set", f"target_every={target_every}",
           "--workers", "2", "--out", str(out), "--quiet"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"offbench eval --algo {algo} failed:\n{proc.stderr[-2000:]}")
    return [[e["normalized"] for e in read_jsonl(run_path(out, DATASET, algo, s) / "evals.jsonl")]
            for s in range(seeds)]


def theirs(python: str, npz: Path, env_id: str, algo: str, seeds: int, updates: int,
           target_every: int, dataset) -> list[list[float]]:
    """Each seed's normalized evaluations from two d3rlpy processes (even and odd seeds)."""
    runner = ROOT / "bench" / "d3rlpy_runner.py"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    procs = [subprocess.Popen([python, str(runner), "fit", "--data", str(npz), "--algo",
                               THEIRS[algo], "--seeds", ",".join(map(str, range(k, seeds, 2))),
                               "--updates", str(updates), "--eval-every", str(EVAL_EVERY),
                               "--episodes", str(EPISODES), "--env", env_id, "--threads", "1",
                               "--target-every", str(target_every)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for k in range(min(2, seeds))]
    outs = [p.communicate() for p in procs]
    if any(p.returncode for p in procs):
        err = next(e for (_, e), p in zip(outs, procs, strict=True) if p.returncode)
        raise SystemExit(f"d3rlpy {THEIRS[algo]} failed:\n{err[-2000:]}")
    by_seed = {s["seed"]: s["returns"] for o, _ in outs
               for s in json.loads(o.strip().splitlines()[-1])["seeds"]}
    return [[dataset.normalize_score(r) for r in by_seed[s]] for s in range(seeds)]


def diff_ci(a: list[float], b: list[float], reps: int = 10_000) -> tuple[float, float]:
    """95% percentile bootstrap CI of mean(b) - mean(a), each side's seeds resampled."""
    rng = np.random.default_rng(0)
    xa, xb = np.asarray(a), np.asarray(b)
    da = xa[rng.integers(len(xa), size=(reps, len(xa)))].mean(1)
    db = xb[rng.integers(len(xb), size=(reps, len(xb)))].mean(1)
    lo, hi = np.percentile(db - da, [2.5, 97.5])
    return float(lo), float(hi)


def report(results: dict, args) -> None:
    print(f"\n{DATASET}, {args.seeds} seeds x {args.updates} updates, hard target copy every "
          f"{args.target_every}, Huber, eval every {EVAL_EVERY} ({EPISODES} episodes); score "
          f"= mean of the last {LAST} normalized evaluations (final alone in brackets)")
    print(f"{'algorithm':<22}{'seeds':<40}{'mean':>8}{'final':>8}")
    for algo, sides in results.items():
        scores = {}
        for side, evals in sides.items():
            last = [statistics.fmean(e[-LAST:]) for e in evals]
            final = [e[-1] for e in evals]
            scores[side] = last
            name = f"{side} {algo if side == 'offbench' else THEIRS[algo]}"
            seeds = ", ".join(f"{x:.1f} ({f:.0f})" for x, f in zip(last, final, strict=True))
            print(f"{name:<22}{seeds:<40}{statistics.fmean(last):8.1f}"
                  f"{statistics.fmean(final):8.1f}")
        if len(scores) == 2:
            a, b = scores["offbench"], scores["d3rlpy"]
            lo, hi = diff_ci(a, b)
            print(f"  d3rlpy - offbench: {statistics.fmean(b) - statistics.fmean(a):+.1f} "
                  f"[{lo:+.1f}, {hi:+.1f}]")
    print(json.dumps(results), file=sys.stderr)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algos", default="bcq", help="of dql, cql, bcq")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--updates", type=int, default=2000, help="per seed")
    p.add_argument("--target-every", type=int, default=500)
    p.add_argument("--d3rlpy", default=str(ROOT / "scratch" / "d3rlpy-venv" / "bin" / "python"),
                   help="python of d3rlpy's venv (see bench/README.md); 'none' to skip")
    args = p.parse_args()
    algos = [a for a in args.algos.split(",") if a]
    if bad := [a for a in algos if a not in THEIRS]:
        p.error(f"--algos: {', '.join(bad)} has no d3rlpy counterpart here ({', '.join(THEIRS)})")
    if args.updates % EVAL_EVERY or args.updates < LAST * EVAL_EVERY:
        p.error(f"--updates must be a multiple of {EVAL_EVERY}, at least {LAST * EVAL_EVERY}")
    have_d3 = args.d3rlpy != "none" and Path(args.d3rlpy).exists()
    if not have_d3:
        print(f"no d3rlpy at {args.d3rlpy}: offbench rows only", file=sys.stderr)
    results: dict = {}
    with tempfile.TemporaryDirectory(prefix="offbench-crosscheck-") as name:
        tmp = Path(name)
        npz, env_id, dataset = prepare(tmp)
        for algo in algos:
            print(f"  offbench {algo}", file=sys.stderr, flush=True)
            sides = {"offbench": ours(algo, args.seeds, args.updates, args.target_every,
                                      tmp / f"runs-{algo}")}
            if have_d3:
                print(f"  d3rlpy {THEIRS[algo]}", file=sys.stderr, flush=True)
                sides["d3rlpy"] = theirs(args.d3rlpy, npz, env_id, algo, args.seeds,
                                         args.updates, args.target_every, dataset)
            results[algo] = sides
    report(results, args)


if __name__ == "__main__":
    main()
