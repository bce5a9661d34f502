"""The machine's fp32 GEMM peak on 1 and 2 cores, and the train loop's share of it.

    python bench/roofline.py [--rounds 3] [--updates 200] [--algos dql,cql,iql,diql,bcq]

Three measurements, each run in fresh single-thread processes, 1 alone and then 2 at
once (the two start their timed part together, after their own warm-up), every
process doing the same fixed work:

- ``gemm``: a bare loop of ``torch.bmm`` on five stacked 256x256 @ 256x256 matrices (the
  2x256 MLP's hidden layer at batch 256 over five seeds). Its 2-process speed-up is the
  ceiling this machine gives two trainers (shared caches, memory bandwidth, clocks).
- each algorithm's train-loop body (one batch gather + ``agent.update``) on five stacked
  seeds, batch 256, 2x256 MLP, synthetic CartPole-sized data (``bench/updates.py``).
- FLOPs per update, counted from the matmuls (:func:`update_flops`): a Linear layer
  ``in -> out`` on R rows costs ``2 R in out`` forward, and a trained layer as much again
  for each of its two gradients (weights, inputs), except that the first layer needs no
  input gradient. So a trained MLP costs ``3 F - 2 R d_obs h1`` for a forward cost ``F``;
  element-wise ops, the optimizer and the target update are not counted.

The loop's FLOP/s over the bare GEMM's FLOP/s, on 1 process and on 2, is its fraction of
the roofline. Rounds interleave every measurement; the table shows medians. Speed on a
shared machine varies: read the ratios, which compare the same minutes. A figure, never
a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import torch
from train import ACTIONS, BATCH, HIDDEN, OBS, warm_agent
from updates import cartpole_like

ALGOS = ["dql", "cql", "iql", "diql", "bcq"]
SEEDS = 5
GEMM = 256  # the bare loop's square size: hidden width and batch
RND_HIDDEN, RND_OUT = (128, 128), 32  # DIQL's defaults


def mlp_flops(dims: list[int], rows: int, trained: bool) -> int:
    """Matmul FLOPs of one pass of an MLP with layer widths ``dims`` over ``rows`` inputs."""
    total = 0
    for i, (fan_in, fan_out) in enumerate(zip(dims, dims[1:], strict=False)):
        fwd = 2 * rows * fan_in * fan_out
        total += fwd
        if trained:
            total += fwd + (fwd if i > 0 else 0)  # weight grad, input grad (not layer 0's)
    return total


def update_flops(algo: str, seeds: int = SEEDS) -> int:
    """Matmul FLOPs of one update of ``seeds`` stacked seeds (the nets each update runs)."""
    q = [OBS, *HIDDEN, ACTIONS]
    v = [OBS, *HIDDEN, 1]
    rnd = [OBS + ACTIONS, *RND_HIDDEN, RND_OUT]

    def f(dims, rows=BATCH):
        return mlp_flops(dims, rows, False)

    def fb(dims, rows=BATCH):
        return mlp_flops(dims, rows, True)

    per_seed = {
        "dql": f(q) + fb(q),  # Q_hat(s'); Q(s) with backward
        "cql": f(q) + fb(q),
        "iql": f(q) + fb(v) + f(v) + 2 * fb(q),  # Q_hat(s), V(s)+bwd, V(s'), Q(s)+bwd, pi(s)+bwd
        "diql": f(q, 2 * BATCH) + fb(v) + f(v) + 2 * f(rnd) + fb(q),  # + RND target, predictor
        "bcq": 3 * f(q) + 2 * fb(q),  # Q(s'), G(s'), Q_hat(s'); Q(s), G(s) with backward
    }[algo]
    return seeds * per_seed


def gemm_work() -> tuple[Callable[[], object], int]:
    """(one step of the bare GEMM loop, its FLOPs)."""
    a, b = torch.randn(SEEDS, GEMM, GEMM), torch.randn(SEEDS, GEMM, GEMM)
    return (lambda: torch.bmm(a, b)), 2 * SEEDS * GEMM ** 3


def loop_work(algo: str) -> tuple[Callable[[], object], int]:
    """(one train-loop step of ``algo`` on five stacked seeds, its matmul FLOPs)."""
    data = cartpole_like()
    agent, gens = warm_agent(algo, data, warmup=300, seeds=SEEDS)
    return (lambda: agent.update(data.sample(BATCH, gens))), update_flops(algo)


def child(what: str, steps: int) -> None:
    """Warm up, say ready, wait for the go line, time ``steps`` steps, print JSON."""
    torch.set_num_threads(1)
    step, flops = gemm_work() if what == "gemm" else loop_work(what)
    for _ in range(20):
        step()
    print("ready", flush=True)
    sys.stdin.readline()
    start = time.perf_counter()
    for _ in range(steps):
        out = step()
    if isinstance(out, dict):
        float(out["loss"].sum())  # the one sync a log point does
    print(json.dumps({"seconds": time.perf_counter() - start, "flops": flops * steps}),
          flush=True)


def run(what: str, steps: int, procs: int) -> float:
    """FLOP/s of ``procs`` processes doing ``steps`` steps each at once (all their work
    over the slowest one's time)."""
    cmd = [sys.executable, __file__, "--child", what, str(steps)]
    ps = [subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
          for _ in range(procs)]
    for p in ps:
        assert p.stdout.readline().strip() == "ready"
    for p in ps:
        p.stdin.write("go\n")
        p.stdin.flush()
    outs = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in ps]
    return sum(o["flops"] for o in outs) / max(o["seconds"] for o in outs)


def measure(algos: list[str], rounds: int, updates: int, gemm_steps: int
            ) -> dict[str, list[float]]:
    fig: dict[str, list[float]] = {}
    for r in range(rounds):
        print(f"round {r + 1}/{rounds}", file=sys.stderr, flush=True)
        for what in ["gemm", *algos]:
            for procs in (1, 2):
                steps = gemm_steps if what == "gemm" else updates
                fig.setdefault(f"{what} {procs}p", []).append(run(what, steps, procs))
    return fig


def table(med: dict[str, float], algos: list[str]) -> list[str]:
    g1, g2 = med["gemm 1p"], med["gemm 2p"]
    lines = [
        f"bare GEMM (bmm {SEEDS}x{GEMM}^3, 1 thread): {g1 / 1e9:.1f} GFLOP/s in 1 process, "
        f"{g2 / 1e9:.1f} GFLOP/s in 2 at once: 2-process ceiling **{g2 / g1:.2f}x**",
        "",
        "| algo | MFLOP/update (5 seeds) | seed-updates/s 1p | seed-updates/s 2p | 2p / 1p "
        "| GFLOP/s 1p | of GEMM peak 1p | of GEMM peak 2p |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for algo in algos:
        flops = update_flops(algo)
        l1, l2 = med[f"{algo} 1p"], med[f"{algo} 2p"]
        lines.append(
            f"| {algo} | {flops / 1e6:.0f} | {SEEDS * l1 / flops:.0f} | {SEEDS * l2 / flops:.0f} "
            f"| {l2 / l1:.2f}x | {l1 / 1e9:.1f} | {l1 / g1:.0%} | {l2 / g2:.0%} |")
    return lines


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], int(sys.argv[3]))
        return
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=200, help="timed updates per process")
    p.add_argument("--gemm-steps", type=int, default=300, help="timed bmm calls per process")
    p.add_argument("--algos", default=",".join(ALGOS))
    args = p.parse_args()
    algos = args.algos.split(",")
    fig = measure(algos, args.rounds, args.updates, args.gemm_steps)
    med = {k: statistics.median(v) for k, v in fig.items()}
    print(f"torch {torch.__version__} ({torch.backends.cpu.get_cpu_capability()}); batch "
          f"{BATCH}, 2x256 MLP, {SEEDS} stacked seeds, 1 thread per process; median of "
          f"{args.rounds} interleaved rounds ({args.updates} updates, {args.gemm_steps} bmm "
          "calls per process)\n")
    print("\n".join(table(med, algos)))
    print(json.dumps({"medians": med, "rounds": fig}), file=sys.stderr)


if __name__ == "__main__":
    main()
