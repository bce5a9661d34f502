"""Updates/s of every built-in agent against d3rlpy, the GEMM ceiling, and one profile.

    python bench/train.py [--rounds 3] [--updates 1000] [--d3rlpy scratch/d3rlpy-venv/bin/python]

The configuration of issue 5: CartPole-v1, 100k transitions (uniform random policy),
batch 256, 2x256 MLP, Adam lr 3e-4. Each round measures, interleaved, our loop body
(one on-device batch gather + ``agent.update``, as ``offbench.train`` runs it) with 1
and 2 torch threads, five seeds as one stacked model, five seeds over two worker
processes (3 + 2 stacked, one thread each), d3rlpy's ``DQN.fit`` / ``DiscreteCQL.fit`` /
``DiscreteBCQ.fit`` on the same arrays in their own venv, and the ceiling: the update's
matrix products alone. Prints medians over rounds and each figure as a fraction of its ceiling.
A figure, never a test.

Every measurement is timed in ``--blocks`` equal blocks (d3rlpy's through its per-step
callback), and reported twice: the whole round's rate, and its best block's. Other
tenants of a shared machine steal time in bursts; the best block measures the code
(what ``timeit`` recommends), the whole round what a user got that minute. Both sides
get the same treatment, and ratios are printed for both.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from itertools import pairwise
from pathlib import Path

import numpy as np
import torch

from offbench.agents import get_algo, make_config
from offbench.agents.base import Transitions
from offbench.agents.batched import stacked_agent

ALGOS = ["dql", "cql", "iql", "diql", "bc", "bcq"]
BATCH, HIDDEN, OBS, ACTIONS = 256, (256, 256), 4, 2
ROOT = Path(__file__).resolve().parents[1]


def cartpole_random(steps: int = 100_000, seed: int = 0) -> dict[str, np.ndarray]:
    """Uniform-random CartPole-v1 transitions (what ``offbench collect --policy random`` does)."""
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(seed)
    cols: dict[str, list] = {k: [] for k in ("observations", "actions", "rewards",
                                             "next_observations", "terminations", "truncations")}
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        a = int(rng.integers(ACTIONS))
        nxt, r, term, trunc, _ = env.step(a)
        for k, v in zip(cols, (obs, a, r, nxt, term, trunc), strict=True):
            cols[k].append(v)
        obs = env.reset()[0] if term or trunc else nxt
    out = {k: np.asarray(v) for k, v in cols.items()}
    out["observations"] = out["observations"].astype(np.float32)
    out["next_observations"] = out["next_observations"].astype(np.float32)
    return out


def transitions(arrays) -> Transitions:
    t = torch.as_tensor
    return Transitions(t(arrays["observations"]), t(arrays["actions"]).long(),
                       t(arrays["rewards"]).float(), t(arrays["next_observations"]),
                       t(arrays["terminations"]).float())


def _config(algo: str, seed: int = 0):
    cls = get_algo(algo)
    extra = {"rnd_updates": 10} if algo == "diql" else {}
    return cls, make_config(cls, {"batch_size": BATCH, "hidden": HIDDEN, "seed": seed, **extra})


def rates(stamps: list[float], work_per_step: float, blocks: int) -> dict[str, float]:
    """Whole-run and best-block rates from ``len(stamps) - 1`` timed steps."""
    n = len(stamps) - 1
    edges = [round(i * n / blocks) for i in range(blocks + 1)]
    best = max((b - a) / (stamps[b] - stamps[a]) for a, b in pairwise(edges) if b > a)
    return {"round": work_per_step * n / (stamps[-1] - stamps[0]), "best": work_per_step * best}


def warm_agent(algo: str, data: Transitions, warmup: int, seeds: int = 1):
    """(agent, generator(s)) for one seed or ``seeds`` stacked, pre-trained and warmed up
    past the point where Adam's moments go denormal."""
    torch.set_flush_denormal(True)  # as offbench.train does
    cls, cfg = _config(algo)
    if seeds == 1:
        torch.manual_seed(0)
        agent, gen = cls(cfg, OBS, ACTIONS), torch.Generator().manual_seed(0)
    else:
        configs = [_config(algo, s)[1] for s in range(seeds)]
        agent = stacked_agent(cls, configs, OBS, ACTIONS).agent
        gen = [torch.Generator().manual_seed(s) for s in range(seeds)]
    if callable(getattr(agent, "pretrain", None)):
        agent.pretrain(data, gen)
    for _ in range(warmup):
        agent.update(data.sample(BATCH, gen))
    return agent, gen


def ours(algo: str, data: Transitions, updates: int, warmup: int, seeds: int = 1,
         blocks: int = 5) -> dict[str, float]:
    """Seed-updates/s of the train loop's body: one seed, or ``seeds`` stacked."""
    agent, gen = warm_agent(algo, data, warmup, seeds)
    stamps = [time.perf_counter()]
    per_block = max(updates // blocks, 1)
    for _ in range(blocks):
        for _ in range(per_block):
            last = agent.update(data.sample(BATCH, gen))
        float(last["loss"].sum())  # the one sync a log point does
        stamps.append(time.perf_counter())
    return rates(stamps, seeds * per_block, blocks)


def _mm_time(dims: list[tuple[int, int]], rows: int, seeds: int | None, backward: bool,
             reps: int, blocks: int = 5) -> tuple[float, float]:
    """Seconds of one pass's GEMMs through Linear layers ``dims`` on ``rows`` inputs:
    (the mean over all ``reps``, the mean within the fastest of ``blocks`` blocks)."""
    def mat(*shape):
        return torch.randn(*((seeds,) if seeds else ()), *shape)

    ops = []
    for i, (fan_in, fan_out) in enumerate(dims):
        x, w, g = mat(rows, fan_in), mat(fan_out, fan_in), mat(rows, fan_out)
        if seeds:
            ops.append(lambda x=x, w=w: torch.bmm(x, w.transpose(1, 2)))
            if backward:
                ops.append(lambda g=g, x=x: torch.bmm(g.transpose(1, 2), x))
                if i > 0:
                    ops.append(lambda g=g, w=w: torch.bmm(g, w))
        else:
            ops.append(lambda x=x, w=w: x @ w.T)
            if backward:
                ops.append(lambda g=g, x=x: g.T @ x)
                if i > 0:
                    ops.append(lambda g=g, w=w: g @ w)
    for op in ops:
        op()
    per_block = max(reps // blocks, 1)
    times = []
    for _ in range(blocks):
        start = time.perf_counter()
        for _ in range(per_block):
            for op in ops:
                op()
        times.append((time.perf_counter() - start) / per_block)
    return sum(times) / len(times), min(times)


def gemm_ceiling(algo: str, seeds: int | None = None, reps: int = 300) -> dict[str, float]:
    """Updates/s if an update were nothing but its matrix products (forward + backward)."""
    q = [(OBS, 256), (256, 256), (256, ACTIONS)]
    v = [(OBS, 256), (256, 256), (256, 1)]
    rnd = [(OBS + ACTIONS, 128), (128, 128), (128, 32)]

    def f(dims, rows=BATCH):
        return np.array(_mm_time(dims, rows, seeds, False, reps))

    def fb(dims, rows=BATCH):
        return np.array(_mm_time(dims, rows, seeds, True, reps))

    passes = {
        "dql": lambda: f(q) + fb(q),  # Q_hat(s'), Q(s) with backward
        "cql": lambda: f(q) + fb(q),
        "bc": lambda: fb(q),
        # Q_hat(s), V(s)+bwd, V(s'), Q(s)+bwd, and the AWR policy pi(s)+bwd (its default)
        "iql": lambda: f(q) + fb(v) + f(v) + 2 * fb(q),
        "diql": lambda: f(q, 2 * BATCH) + fb(v) + f(v) + 2 * f(rnd) + fb(q),
        "bcq": lambda: 3 * f(q) + 2 * fb(q),  # Q(s'), G(s'), Q_hat(s'); Q(s), G(s) with bwd
    }
    seconds = passes[algo]()
    return {"round": (seeds or 1) / seconds[0], "best": (seeds or 1) / seconds[1]}


def d3rlpy(python: str, npz: Path, algo: str, updates: int, threads: int,
           blocks: int = 5) -> dict[str, float] | None:
    cmd = [python, str(ROOT / "bench" / "d3rlpy_runner.py"), "train", "--data", str(npz),
           "--algo", algo, "--updates", str(updates), "--threads", str(threads),
           "--blocks", str(blocks)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        print(f"d3rlpy {algo} failed: {res.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return None
    out = json.loads(res.stdout.strip().splitlines()[-1])
    return {"round": out["updates_per_s"], "best": out["best_block_updates_per_s"]}


def workers(algo: str, npz: Path, updates: int, warmup: int, blocks: int) -> dict[str, float]:
    """Five seeds over two single-thread processes (3 + 2 stacked), run at the same time.

    The best-block figure sums each process's best block, which need not coincide.
    """
    procs = [subprocess.Popen([sys.executable, __file__, "--child", algo, str(npz), str(k),
                               str(updates), str(warmup), str(blocks)],
                              stdout=subprocess.PIPE, text=True)
             for k in (3, 2)]
    outs = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    return {k: sum(o[k] for o in outs) for k in ("round", "best")}


def child(algo: str, npz: str, seeds: int, updates: int, warmup: int, blocks: int) -> None:
    torch.set_num_threads(1)
    print(json.dumps(ours(algo, transitions(np.load(npz)), updates, warmup, seeds, blocks)),
          flush=True)


def profile(algo: str, data: Transitions, updates: int = 200) -> None:
    """Top ops by self CPU time over ``updates`` updates of one seed."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as prof

    agent, gen = warm_agent(algo, data, warmup=300)
    with prof(activities=[ProfilerActivity.CPU]) as p:
        for _ in range(updates):
            agent.update(data.sample(BATCH, gen))
    events = sorted(p.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events)
    print(f"\nprofile of one {algo} update (self CPU time, {updates} updates, 1 thread):")
    for e in events[:10]:
        print(f"  {e.key:<38} {e.self_cpu_time_total / updates:8.1f} us "
              f"{100 * e.self_cpu_time_total / total:5.1f}%  calls/update "
              f"{e.count / updates:.0f}")
    print(f"  {'total':<38} {total / updates:8.1f} us")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], *map(int, sys.argv[4:8]))
        return
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--blocks", type=int, default=5, help="timed blocks per measurement")
    p.add_argument("--algos", default=",".join(ALGOS))
    p.add_argument("--d3rlpy", default=str(ROOT / "scratch" / "d3rlpy-venv" / "bin" / "python"),
                   help="python of d3rlpy's venv (see bench/README.md); 'none' to skip")
    p.add_argument("--no-workers", action="store_true", help="skip the 2-process figure")
    p.add_argument("--no-profile", action="store_true")
    args = p.parse_args()
    algos = args.algos.split(",")
    have_d3 = args.d3rlpy != "none" and Path(args.d3rlpy).exists()

    arrays = cartpole_random()
    data = transitions(arrays)
    tmp = Path(tempfile.mkdtemp(prefix="offbench-bench-"))
    npz = tmp / "cartpole.npz"
    np.savez(npz, **arrays, num_actions=ACTIONS)

    fig: dict[str, dict[str, list[float]]] = {"round": {}, "best": {}}

    def put(key, value):
        if value is not None:
            for kind in fig:
                fig[kind].setdefault(key, []).append(value[kind])

    theirs = {"dql": "dqn", "cql": "cql", "bcq": "bcq"}
    for r in range(args.rounds):
        print(f"round {r + 1}/{args.rounds}", file=sys.stderr, flush=True)
        for threads in (1, 2):
            torch.set_num_threads(threads)
            for algo in algos:
                put(f"{algo} {threads}t", ours(algo, data, args.updates, args.warmup,
                                               blocks=args.blocks))
                if have_d3 and algo in theirs:  # right after ours: the same minute's machine
                    put(f"d3rlpy {theirs[algo]} {threads}t",
                        d3rlpy(args.d3rlpy, npz, theirs[algo], args.updates // 2, threads,
                               args.blocks))
        torch.set_num_threads(1)
        for algo in algos:
            put(f"{algo} x5 stacked", ours(algo, data, args.updates // 2, args.warmup, seeds=5,
                                           blocks=args.blocks))
            if not args.no_workers:
                put(f"{algo} x5 2 workers", workers(algo, npz, args.updates // 2, args.warmup,
                                                              args.blocks))
            put(f"{algo} ceiling", gemm_ceiling(algo))
            put(f"{algo} ceiling x5", gemm_ceiling(algo, seeds=5))

    med = {kind: {k: statistics.median(v) for k, v in f.items()} for kind, f in fig.items()}
    spread = {k: (max(v) - min(v)) / statistics.median(v) for k, v in fig["round"].items()}
    print(f"torch {torch.__version__}; CartPole-v1 100k random transitions; batch {BATCH}, "
          f"2x256 MLP, Adam 3e-4; median of {args.rounds} interleaved rounds "
          f"({args.updates} updates each, after {args.warmup} warm-up, timed in "
          f"{args.blocks} blocks)")
    print("(seed-updates/s for x5 rows; round = the whole round's rate, best = its best "
          "block's; ceiling = GEMMs alone, 1 thread; 2t rows against the 1-thread ceiling; "
          "2-worker rows against twice it)")
    print(f"\n{'figure':<22}{'round':>8}{'spread':>8}{'best':>8}{'of ceiling':>12}")
    for key in sorted(med["round"], key=lambda k: (k.split()[0] not in algos, k)):
        algo = key.split()[0]
        ceil = None
        if algo in algos and "ceiling" not in key:
            ceil = med["best"].get(f"{algo} ceiling x5" if "x5" in key else f"{algo} ceiling")
            if ceil and "workers" in key:
                ceil *= 2  # two processes, each with its own core's ceiling
        frac = f"{med['best'][key] / ceil:11.0%}" if ceil else ""
        print(f"{key:<22}{med['round'][key]:8.0f}{spread[key]:8.0%}{med['best'][key]:8.0f} "
              f"{frac}")
    print("\nratios, round / best (1 thread unless said):")

    def ratio(a: str, b: str) -> str | None:
        if a not in med["round"] or b not in med["round"]:
            return None
        return " / ".join(f"{med[kind][a] / med[kind][b]:.2f}x" for kind in ("round", "best"))

    lines = []
    for algo, d3 in theirs.items():
        for t in ("1t", "2t"):
            lines.append((f"{algo} {t} / d3rlpy {d3} {t}", ratio(f"{algo} {t}", f"d3rlpy {d3} {t}")))
        for multi in ("x5 stacked", "x5 2 workers"):
            lines.append((f"{algo} {multi} (seed-updates/s) / d3rlpy {d3} 1t",
                          ratio(f"{algo} {multi}", f"d3rlpy {d3} 1t")))
    for algo in algos:
        for multi in ("x5 stacked", "x5 2 workers"):
            lines.append((f"{algo} {multi} / {algo} 1 seed", ratio(f"{algo} {multi}", f"{algo} 1t")))
    for label, value in lines:
        if value:
            print(f"  {label}: {value}")
    print(json.dumps({"medians": med, "rounds": fig}), file=sys.stderr)
    if not args.no_profile:
        torch.set_num_threads(1)
        for algo in ("dql", "iql"):
            if algo in algos:
                profile(algo, data)


if __name__ == "__main__":
    main()
