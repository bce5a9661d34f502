"""The leaderboard's unit of work end to end, as a user with two cores sees it.

    python bench/e2e.py [--updates 10000] [--rounds 3] [--algos dql,cql] [--main/--no-main]
                        [--d3rlpy scratch/d3rlpy-venv/bin/python]

One job: 5 seeds of ALGO on offbench/cartpole/dqlrnd-v0, ``--updates`` updates each,
evaluated every 500 updates with 10 episodes (the leaderboard protocol). Timed as a user
runs it, by the wall clock around a whole command:

- offbench: ``offbench eval --algo ALGO --seeds 0-4 --steps N --eval-every 500
  --eval-episodes 10`` into a fresh ``--out`` in a temp folder, with the engine's own
  defaults for workers and stacking (whatever the engine is when this runs);
- d3rlpy 2.8.1, its best 2-core set-up: two processes of one torch thread each, seeds
  split 3 + 2, each process running ``DQN`` / ``DiscreteCQL`` / ``DiscreteBCQ.fit`` (for
  ``--algos`` dql, cql, bcq) seed after seed with an
  ``EnvironmentEvaluator`` (10 episodes) every 500 steps, no logger, no progress bar, on
  the same arrays (batch 256, 2x256 MLP, Adam lr 3e-4: bench/train.py's configuration).

Both run back to back for each algorithm; rounds are interleaved and the side that goes
first alternates, so a ratio compares the same minutes of a shared machine. Prints
medians over rounds: wall times, end-to-end seed-updates/s (all seeds' updates over the
command's wall time), the ratio d3rlpy / offbench, and each side's fixed cost. ``--main``
also times the README's main job, ``offbench eval --algo diql`` with its defaults.

offbench's fixed cost is read from the run folders: command start to the first
``config.json`` a trainer wrote (right before its first update: interpreter, imports,
checks, dataset load), and the command's wall time minus the
longest pretrain + train + eval time any seed recorded (everything that is not learning
or evaluating, checkpoints and exit included). d3rlpy's start-up is command start to its
first process's first update. A figure, never a test.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATASET = "offbench/cartpole/dqlrnd-v0"
SEEDS = 5
EVAL_EVERY, EPISODES = 500, 10
THEIRS = {"dql": "dqn", "cql": "cql", "bcq": "bcq"}


def offbench_cmd() -> list[str]:
    """The ``offbench`` a user types: the console script beside this Python, if any."""
    script = Path(sys.executable).with_name("offbench")
    return [str(script)] if script.exists() else [sys.executable, "-m", "offbench.cli"]


def prepare(tmp: Path) -> tuple[Path, str, object]:
    """Install the dataset if needed (untimed) and export its arrays for d3rlpy."""
    from offbench.data import load_dataset
    from offbench.envs.evaluate import env_id_of

    ds = load_dataset(DATASET, download=True)
    npz = tmp / "data.npz"
    np.savez(npz, observations=ds.observations.astype(np.float32), actions=ds.actions,
             rewards=ds.rewards, terminations=ds.terminations, truncations=ds.truncations,
             num_actions=ds.num_actions)
    return npz, env_id_of(ds), ds


def run_offbench(args: list[str], out: Path) -> dict:
    """Wall time of one ``offbench eval`` command and its fixed costs, from its run folders."""
    start_epoch, start = time.time(), time.perf_counter()
    proc = subprocess.run([*offbench_cmd(), "eval", *args, "--out", str(out), "--quiet"],
                          capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"offbench eval {' '.join(args)} failed:\n{proc.stderr[-2000:]}")
    summaries = [json.loads(p.read_text()) for p in sorted(out.rglob("summary.json"))]
    configs = [p.stat().st_mtime for p in out.rglob("config.json")]
    # A seed's times sum every piece it trained in; trainers run side by side.
    busy = max(s.get("pretrain_time_s", 0.0) + s["train_time_s"] + s["eval_time_s"]
               for s in summaries)
    return {"wall": wall, "startup": min(configs) - start_epoch if configs else None,
            "not_learning": wall - busy, "seed_updates": sum(s["num_updates"] for s in summaries),
            "normalized": [s["final_normalized"] for s in summaries]}


def run_d3rlpy(python: str, npz: Path, env_id: str, algo: str, updates: int) -> dict:
    """Two single-thread d3rlpy processes, seeds 0,2,4 and 1,3, started together."""
    runner = ROOT / "bench" / "d3rlpy_runner.py"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    start_epoch, start = time.time(), time.perf_counter()
    procs = [subprocess.Popen([python, str(runner), "fit", "--data", str(npz), "--algo", algo,
                               "--seeds", ",".join(map(str, range(k, SEEDS, 2))),
                               "--updates", str(updates), "--eval-every", str(EVAL_EVERY),
                               "--episodes", str(EPISODES), "--env", env_id, "--threads", "1"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for k in (0, 1)]
    outs = [p.communicate() for p in procs]
    wall = time.perf_counter() - start
    if any(p.returncode for p in procs):
        err = next(e for (_, e), p in zip(outs, procs, strict=True) if p.returncode)
        raise SystemExit(f"d3rlpy {algo} failed:\n{err[-2000:]}")
    docs = [json.loads(o.strip().splitlines()[-1]) for o, _ in outs]
    firsts = [d["first_update_at"] for d in docs if d["first_update_at"]]
    return {"wall": wall, "startup": min(firsts) - start_epoch if firsts else None,
            "seed_updates": updates * sum(len(d["seeds"]) for d in docs),
            "returns": [s["final_return"] for d in docs for s in d["seeds"]]}


def job(algo: str, updates: int) -> list[str]:
    return ["--algo", algo, "--dataset", DATASET, "--seeds", f"0-{SEEDS - 1}",
            "--steps", str(updates), "--eval-every", str(EVAL_EVERY),
            "--eval-episodes", str(EPISODES)]


def one_round(r: int, args, npz: Path, env_id: str, tmp: Path, fig: dict) -> None:
    """Every measurement once; within an algorithm the side that goes first alternates."""
    for algo in args.algos:
        sides = [("offbench", lambda a=algo: run_offbench(job(a, args.updates),
                                                          tmp / f"runs-{a}-{r}"))]
        if args.d3rlpy and algo in THEIRS:
            sides.append(("d3rlpy", lambda a=algo: run_d3rlpy(args.d3rlpy, npz, env_id,
                                                              THEIRS[a], args.updates)))
        for side, measure in sides if r % 2 == 0 else sides[::-1]:
            print(f"  round {r + 1}: {side} {algo}", file=sys.stderr, flush=True)
            fig.setdefault((side, algo), []).append(measure())
    if args.main:
        print(f"  round {r + 1}: offbench eval --algo diql", file=sys.stderr, flush=True)
        fig.setdefault(("offbench", "main"), []).append(
            run_offbench(["--algo", "diql"], tmp / f"runs-main-{r}"))
    for path in tmp.glob("runs-*"):
        shutil.rmtree(path)  # a fresh --out every time; checkpoints add up


def _med(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if r.get(key) is not None]
    return statistics.median(values) if values else None


def _f(x, spec=".1f") -> str:
    return "-" if x is None else format(x, spec)


def report(fig: dict, args, dataset) -> None:
    print(f"\n{DATASET}, {SEEDS} seeds x {args.updates} updates, eval every {EVAL_EVERY} "
          f"({EPISODES} episodes); {os.cpu_count()} CPUs; median of {args.rounds} "
          "interleaved rounds; wall = the whole command")
    head = (f"{'job':<26}{'wall s':>8}{'seed-upd/s':>12}{'start-up s':>12}{'not learning s':>16}"
            f"{'mean norm.':>12}")
    print(head)
    for (side, algo), rows in fig.items():
        label = "offbench eval --algo diql" if algo == "main" else f"{side} {algo}"
        wall = _med(rows, "wall")
        if side == "offbench":
            norms = [x for r in rows for x in r["normalized"] if x is not None]
        else:
            norms = [dataset.normalize_score(x) for r in rows for x in r["returns"]]
        score = statistics.fmean(norms) if norms and None not in norms else None
        print(f"{label:<26}{wall:8.1f}{rows[0]['seed_updates'] / wall:12.0f}"
              f"{_f(_med(rows, 'startup')):>12}{_f(_med(rows, 'not_learning')):>16}"
              f"{_f(score):>12}")
    for algo in args.algos:
        ours, theirs = fig.get(("offbench", algo)), fig.get(("d3rlpy", algo))
        if ours and theirs:
            ratios = [t["wall"] / o["wall"] for o, t in zip(ours, theirs, strict=True)]
            print(f"  {algo}: d3rlpy wall / offbench wall = {statistics.median(ratios):.2f}x "
                  f"(rounds: {', '.join(f'{x:.2f}' for x in ratios)})")
    print("start-up: command start to the first update; not learning: wall "
          "minus the longest pretrain + train + eval of any seed (offbench only)")
    if ("offbench", "main") in fig:
        n = fig[("offbench", "main")][0]["seed_updates"] // SEEDS
        print(f"main job: `offbench eval --algo diql` with its defaults ({SEEDS} seeds x {n} "
              "updates and its default evaluations)")
    print(json.dumps({f"{s} {a}": rows for (s, a), rows in fig.items()}), file=sys.stderr)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=10_000, help="per seed")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--algos", default="dql,cql")
    p.add_argument("--main", action=argparse.BooleanOptionalAction, default=True,
                   help="also time `offbench eval --algo diql` with its defaults")
    p.add_argument("--d3rlpy", default=str(ROOT / "scratch" / "d3rlpy-venv" / "bin" / "python"),
                   help="python of d3rlpy's venv (see bench/README.md); 'none' to skip")
    args = p.parse_args()
    args.algos = [a for a in args.algos.split(",") if a]
    if args.updates % EVAL_EVERY:
        p.error(f"--updates must be a multiple of {EVAL_EVERY} (d3rlpy fits whole epochs)")
    if args.d3rlpy == "none" or not Path(args.d3rlpy).exists():
        print(f"no d3rlpy at {args.d3rlpy}: offbench rows only", file=sys.stderr)
        args.d3rlpy = None
    fig: dict = {}
    with tempfile.TemporaryDirectory(prefix="offbench-e2e-") as name:
        tmp = Path(name)
        npz, env_id, dataset = prepare(tmp)
        for r in range(args.rounds):
            one_round(r, args, npz, env_id, tmp, fig)
    report(fig, args, dataset)


if __name__ == "__main__":
    main()
