"""bfloat16 against float32 training: speed in the real loop, and scores under the
leaderboard protocol.

    python bench/precision.py --speed  [--updates 2000] [--rounds 3] [--algos dql,cql,...]
    python bench/precision.py --scores [--runs scratch/precision-runs] [--updates 10000]
                                       [--algos ...] [--datasets cartpole,...] [--seeds 0-4]

``--speed``: for each algorithm, ``offbench eval --seeds 0-4 --steps N --json`` in fp32
and in bf16 (``--precision``), fresh ``--out`` each time, rounds interleaved and the
precision that goes first alternating; prints medians of seed-updates/s (from the runs'
summaries: all seeds' updates over the longest train time a seed recorded; trainers run
side by side) and of the command's wall time, and the ratios.

``--scores``: 5 seeds x algorithms x ``offbench/<dataset>/dqlrnd-v0``, the leaderboard
protocol (10,000 updates, ``--eval-every 500``, ``--eval-episodes 10``), in fp32 and in
bf16. Runs are kept under ``--runs``/<updates>/<precision>/ and every command passes
``--resume``: an interrupted sweep continues where it stopped, and a rerun of the same
command with every run complete only prints the table. Prints a Markdown table per
algorithm x dataset (and all datasets per algorithm): mean and IQM of the final
normalized score in each precision, and the mean of bf16 - fp32 with a 95% percentile
bootstrap CI, seeds paired (10,000 resamples, rng seed 0; over all datasets the seeds
are resampled within each dataset). Scores do not depend on machine load, so the sweep
can run at low priority (``nice -n 19``). Neither mode is a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ALGOS = ["dql", "cql", "iql", "diql", "bc"]
DATASETS = ["cartpole", "mountaincar", "acrobot"]
PRECISIONS = ["fp32", "bf16"]
EVAL_EVERY, EPISODES, REPS = 500, 10, 10_000


def offbench_cmd() -> list[str]:
    """The ``offbench`` a user types: the console script beside this Python, if any."""
    script = Path(sys.executable).with_name("offbench")
    return [str(script)] if script.exists() else [sys.executable, "-m", "offbench.cli"]


def dataset_id(name: str) -> str:
    return name if "/" in name else f"offbench/{name}/dqlrnd-v0"


def eval_args(algo: str, dataset: str, seeds: str, updates: int, precision: str) -> list[str]:
    return ["eval", "--algo", algo, "--dataset", dataset, "--seeds", seeds,
            "--steps", str(updates), "--eval-every", str(EVAL_EVERY),
            "--eval-episodes", str(EPISODES), "--precision", precision, "--quiet"]


def seed_updates_per_s(runs: list[dict]) -> float:
    """Every seed's updates over the longest train time any seed recorded.

    Trainers run side by side and a seed's train time sums every piece it trained in,
    so the longest is the command's training time, whatever the engine's plan of
    stacks, workers and pieces.
    """
    return sum(r["num_updates"] for r in runs) / max(r["train_time_s"] for r in runs)


def speed_once(algo: str, precision: str, updates: int, out: Path) -> dict:
    start = time.perf_counter()
    proc = subprocess.run([*offbench_cmd(), *eval_args(algo, "offbench/cartpole/dqlrnd-v0",
                                                       "0-4", updates, precision),
                           "--json", "--out", str(out)], capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"offbench eval --algo {algo} --precision {precision} failed:\n"
                         f"{(proc.stdout + proc.stderr)[-2000:]}")
    runs = json.loads(proc.stdout)["runs"]
    return {"wall": wall, "rate": seed_updates_per_s(runs)}


def speed(args) -> None:
    fig: dict[tuple[str, str], list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="offbench-precision-") as tmp:
        for r in range(args.rounds):
            for algo in args.algos:
                for precision in PRECISIONS if r % 2 == 0 else PRECISIONS[::-1]:
                    print(f"  round {r + 1}: {algo} {precision}", file=sys.stderr, flush=True)
                    out = Path(tmp) / f"{algo}-{precision}-{r}"
                    fig.setdefault((algo, precision), []).append(
                        speed_once(algo, precision, args.updates, out))
    print(f"\noffbench eval, offbench/cartpole/dqlrnd-v0, seeds 0-4 x {args.updates} updates, "
          f"eval every {EVAL_EVERY} ({EPISODES} episodes); median of {args.rounds} "
          "interleaved rounds\n")
    print("| algo | fp32 seed-updates/s | bf16 seed-updates/s | bf16 / fp32 | fp32 wall s "
          "| bf16 wall s | wall fp32 / bf16 |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for algo in args.algos:
        a, b = fig[(algo, "fp32")], fig[(algo, "bf16")]
        rate = [statistics.median(x["rate"] for x in rows) for rows in (a, b)]
        wall = [statistics.median(x["wall"] for x in rows) for rows in (a, b)]
        print(f"| {algo} | {rate[0]:.0f} | {rate[1]:.0f} | {rate[1] / rate[0]:.2f}x "
              f"| {wall[0]:.1f} | {wall[1]:.1f} | {wall[0] / wall[1]:.2f}x |")
    print(json.dumps({f"{a} {p}": rows for (a, p), rows in fig.items()}), file=sys.stderr)


def finals(out: Path, algo: str, dataset: str, seeds: list[int]) -> list[float] | None:
    """Each seed's final normalized score, or None while a run is incomplete."""
    from offbench.runs import run_path

    paths = [run_path(out, dataset, algo, s) / "summary.json" for s in seeds]
    if not all(p.exists() for p in paths):
        return None
    return [json.loads(p.read_text())["final_normalized"] for p in paths]


def train_cell(cmd: list[str], tries: int = 3) -> subprocess.CompletedProcess:
    """Run one cell's command; a crash (not a one-line user error, exit 2) is tried again
    after a pause, as the source tree may be mid-edit during a long sweep."""
    for attempt in range(tries):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode in (0, 2) or attempt == tries - 1:
            return proc
        print(f"  exit {proc.returncode}, trying again in 60 s", file=sys.stderr, flush=True)
        time.sleep(60)
    return proc


def sweep(args, seeds: list[int]) -> dict[tuple[str, str, str], str]:
    """Train every missing run (pairs of precisions together); returns the failures."""
    failed = {}
    cells = [(d, a, p) for d in args.datasets for a in args.algos for p in PRECISIONS]
    for k, (dataset, algo, precision) in enumerate(cells, 1):
        out = args.runs / str(args.updates) / precision
        if finals(out, algo, dataset, seeds) is not None:
            continue
        print(f"[{k}/{len(cells)}] {time.strftime('%H:%M:%S')} {algo} {dataset} {precision}",
              file=sys.stderr, flush=True)
        proc = train_cell([*offbench_cmd(), *eval_args(algo, dataset, args.seeds,
                                                       args.updates, precision),
                           "--out", str(out), "--resume"])
        if proc.returncode != 0:  # e.g. a diverged run: report it, keep sweeping
            lines = (proc.stdout + proc.stderr).strip().splitlines() or ["(no output)"]
            failed[(dataset, algo, precision)] = lines[-1]
            print(f"  failed: {lines[-1]}", file=sys.stderr, flush=True)
    return failed


def paired_ci(pairs: list[np.ndarray], rng_seed: int = 0) -> tuple[float, float, float]:
    """Mean of bf16 - fp32 and its 95% bootstrap CI; each array holds one dataset's
    per-seed differences, resampled within that dataset."""
    rng = np.random.default_rng(rng_seed)
    boots = np.zeros(REPS)
    for d in pairs:
        boots += d[rng.integers(0, len(d), (REPS, len(d)))].mean(axis=1)
    boots /= len(pairs)
    point = float(np.mean([d.mean() for d in pairs]))
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return point, float(lo), float(hi)


def _row(algo: str, label: str, cells: list[tuple[np.ndarray, np.ndarray]]) -> str:
    from offbench.report.stats import iqm

    a = np.concatenate([c[0] for c in cells])
    b = np.concatenate([c[1] for c in cells])
    point, lo, hi = paired_ci([c[1] - c[0] for c in cells])
    return (f"| {algo} | {label} | {a.mean():.1f} | {b.mean():.1f} | {iqm(a):.1f} | "
            f"{iqm(b):.1f} | {point:+.1f} | [{lo:+.1f}, {hi:+.1f}] | {len(a)} |")


def table(args, seeds: list[int], failed: dict) -> None:
    print(f"\nfinal normalized score, seeds {args.seeds}, {args.updates} updates, eval every "
          f"{EVAL_EVERY} ({EPISODES} episodes); bf16 - fp32 paired by seed, 95% bootstrap "
          f"CI ({REPS} resamples, rng seed 0)\n")
    print("| algo | dataset | fp32 mean | bf16 mean | fp32 IQM | bf16 IQM | bf16 - fp32 | "
          "95% CI | pairs |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: |")
    missing = []
    for algo in args.algos:
        cells = []
        for dataset in args.datasets:
            pair = [finals(args.runs / str(args.updates) / p, algo, dataset, seeds)
                    for p in PRECISIONS]
            if any(x is None or None in x for x in pair):
                why = [failed.get((dataset, algo, p)) for p in PRECISIONS]
                missing.append(f"{algo} {dataset}: {next((w for w in why if w), 'incomplete')}")
                continue
            cells.append(tuple(np.asarray(x, dtype=np.float64) for x in pair))
            print(_row(algo, dataset.split("/")[1], [cells[-1]]))
        if len(cells) > 1:
            print(_row(algo, "all datasets", cells))
    for line in missing:
        print(f"\nnot in the table: {line}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--speed", action="store_true", help="bf16 / fp32 speed in offbench eval")
    p.add_argument("--scores", action="store_true", help="the score sweep and its table")
    p.add_argument("--algos", default=",".join(ALGOS))
    p.add_argument("--datasets", default=",".join(DATASETS),
                   help="names (cartpole -> offbench/cartpole/dqlrnd-v0) or dataset ids")
    p.add_argument("--updates", type=int, default=None,
                   help="per seed (default: 2000 for --speed, 10000 for --scores)")
    p.add_argument("--rounds", type=int, default=3, help="--speed rounds")
    p.add_argument("--seeds", default="0-4", help="--scores seeds")
    p.add_argument("--runs", type=Path, default=ROOT / "scratch" / "precision-runs",
                   help="--scores run folders (kept, resumed)")
    args = p.parse_args()
    args.algos = [a for a in args.algos.split(",") if a]
    args.datasets = [dataset_id(d) for d in args.datasets.split(",") if d]
    if not (args.speed or args.scores):
        p.error("pass --speed, --scores or both")
    if args.speed:
        speed(argparse.Namespace(**{**vars(args), "updates": args.updates or 2000}))
    if args.scores:
        from offbench.train import parse_seeds

        args.updates = args.updates or 10_000
        seeds = parse_seeds(args.seeds)
        table(args, seeds, sweep(args, seeds))


if __name__ == "__main__":
    main()
