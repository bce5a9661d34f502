"""Updates/s of every built-in agent against d3rlpy, the GEMM ceiling, and one profile.

    python bench/train.py [--rounds 3] [--updates 1000] [--d3rlpy scratch/d3rlpy-venv/bin/python]

The configuration of issue 5: CartPole-v1, 100k transitions (uniform random policy),
batch 256, 2x256 MLP, Adam lr 3e-4. Each round measures, interleaved, our loop body
(one on-device batch gather + ``agent.update``, as ``offbench.train`` runs it) with 1
and 2 torch threads, five seeds as one stacked model, five seeds over two worker
processes (3 + 2 stacked, one thread each), d3rlpy's ``DQN.fit`` / ``DiscreteCQL.fit``
on the same arrays in their own venv, and the ceiling: the update's matrix products
alone. Prints medians over rounds and each figure as a fraction of its ceiling.
A figure, never a test.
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
import torch

from offbench.agents import get_algo, make_config
from offbench.agents.base import Transitions
from offbench.agents.batched import stacked_agent

ALGOS = ["dql", "cql", "iql", "diql", "bc"]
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


def ours(algo: str, data: Transitions, updates: int, warmup: int, seeds: int = 1) -> float:
    """Seed-updates/s of the train loop's body: one seed, or ``seeds`` stacked."""
    torch.set_flush_denormal(True)  # as offbench.train does
    cls, cfg = _config(algo)
    if seeds == 1:
        torch.manual_seed(0)
        agent, gen = cls(cfg, OBS, ACTIONS), torch.Generator().manual_seed(0)
    else:
        configs = [_config(algo, s)[1] for s in range(seeds)]
        agent, _ = stacked_agent(cls, configs, OBS, ACTIONS)
        gen = [torch.Generator().manual_seed(s) for s in range(seeds)]
    if callable(getattr(agent, "pretrain", None)):
        agent.pretrain(data, gen)
    for _ in range(warmup):  # past the point where Adam's moments go denormal
        agent.update(data.sample(BATCH, gen))
    start = time.perf_counter()
    for _ in range(updates):
        last = agent.update(data.sample(BATCH, gen))
    float(last["loss"].sum())  # the one sync a log point does
    return seeds * updates / (time.perf_counter() - start)


def _mm_time(dims: list[tuple[int, int]], rows: int, seeds: int | None, backward: bool,
             reps: int) -> float:
    """Seconds of one pass's GEMMs through Linear layers ``dims`` on ``rows`` inputs."""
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
    start = time.perf_counter()
    for _ in range(reps):
        for op in ops:
            op()
    return (time.perf_counter() - start) / reps


def gemm_ceiling(algo: str, seeds: int | None = None, reps: int = 300) -> float:
    """Updates/s if an update were nothing but its matrix products (forward + backward)."""
    q = [(OBS, 256), (256, 256), (256, ACTIONS)]
    v = [(OBS, 256), (256, 256), (256, 1)]
    rnd = [(OBS + ACTIONS, 128), (128, 128), (128, 32)]

    def f(dims, rows=BATCH):
        return _mm_time(dims, rows, seeds, False, reps)

    def fb(dims, rows=BATCH):
        return _mm_time(dims, rows, seeds, True, reps)

    passes = {
        "dql": lambda: f(q) + fb(q),  # Q_hat(s'), Q(s) with backward
        "cql": lambda: f(q) + fb(q),
        "bc": lambda: fb(q),
        "iql": lambda: f(q) + fb(v) + f(v) + fb(q),  # Q_hat(s), V(s)+bwd, V(s'), Q(s)+bwd
        "diql": lambda: f(q, 2 * BATCH) + fb(v) + f(v) + 2 * f(rnd) + fb(q),
    }
    return (seeds or 1) / passes[algo]()


def d3rlpy(python: str, npz: Path, algo: str, updates: int, threads: int) -> float | None:
    cmd = [python, str(ROOT / "bench" / "d3rlpy_runner.py"), "train", "--data", str(npz),
           "--algo", algo, "--updates", str(updates), "--threads", str(threads)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        print(f"d3rlpy {algo} failed: {res.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return None
    return json.loads(res.stdout.strip().splitlines()[-1])["updates_per_s"]


def workers(algo: str, npz: Path, updates: int, warmup: int) -> float:
    """Five seeds over two single-thread processes (3 + 2 stacked), run at the same time."""
    procs = [subprocess.Popen([sys.executable, __file__, "--child", algo, str(npz), str(k),
                               str(updates), str(warmup)], stdout=subprocess.PIPE, text=True)
             for k in (3, 2)]
    return sum(float(p.communicate()[0].strip().splitlines()[-1]) for p in procs)


def child(algo: str, npz: str, seeds: int, updates: int, warmup: int) -> None:
    torch.set_num_threads(1)
    print(ours(algo, transitions(np.load(npz)), updates, warmup, seeds), flush=True)


def profile(algo: str, data: Transitions, updates: int = 200) -> None:
    """Top ops by self CPU time over ``updates`` updates of one seed."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as prof

    cls, cfg = _config(algo)
    torch.manual_seed(0)
    agent, gen = cls(cfg, OBS, ACTIONS), torch.Generator().manual_seed(0)
    if callable(getattr(agent, "pretrain", None)):
        agent.pretrain(data, gen)
    for _ in range(300):
        agent.update(data.sample(BATCH, gen))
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
        child(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6]))
        return
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=300)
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

    fig: dict[str, list[float]] = {}

    def put(key, value):
        if value is not None:
            fig.setdefault(key, []).append(value)

    for r in range(args.rounds):
        print(f"round {r + 1}/{args.rounds}", file=sys.stderr, flush=True)
        for threads in (1, 2):
            torch.set_num_threads(threads)
            for algo in algos:
                put(f"{algo} {threads}t", ours(algo, data, args.updates, args.warmup))
            if have_d3:
                for d3 in ("dqn", "cql"):
                    put(f"d3rlpy {d3} {threads}t",
                        d3rlpy(args.d3rlpy, npz, d3, args.updates // 2, threads))
        torch.set_num_threads(1)
        for algo in algos:
            put(f"{algo} x5 stacked", ours(algo, data, args.updates // 2, args.warmup, seeds=5))
            if not args.no_workers:
                put(f"{algo} x5 2 workers", workers(algo, npz, args.updates // 2, args.warmup))
            put(f"{algo} ceiling", gemm_ceiling(algo))
            put(f"{algo} ceiling x5", gemm_ceiling(algo, seeds=5))

    med = {k: statistics.median(v) for k, v in fig.items()}
    spread = {k: (max(v) - min(v)) / statistics.median(v) for k, v in fig.items()}
    print(f"torch {torch.__version__}; CartPole-v1 100k random transitions; batch {BATCH}, "
          f"2x256 MLP, Adam 3e-4; median of {args.rounds} interleaved rounds "
          f"({args.updates} updates each, after {args.warmup} warm-up)")
    print("(seed-updates/s for x5 rows; ceiling = GEMMs alone, 1 thread; 2t rows against "
          "the 1-thread ceiling; 2-worker rows against twice it)")
    print(f"\n{'figure':<24}{'updates/s':>11}{'spread':>8}{'of ceiling':>12}")
    for key in sorted(med, key=lambda k: (k.split()[0] not in algos, k)):
        algo = key.split()[0]
        ceil = None
        if algo in algos and "ceiling" not in key:
            ceil = med.get(f"{algo} ceiling x5" if "x5" in key else f"{algo} ceiling")
            if ceil and "workers" in key:
                ceil *= 2  # two processes, each with its own core's ceiling
        frac = f"{med[key] / ceil:11.0%}" if ceil else ""
        print(f"{key:<24}{med[key]:11.0f}{spread[key]:8.0%} {frac}")
    print("\nratios (1 thread unless said):")
    for ours_key, theirs in (("dql", "d3rlpy dqn"), ("cql", "d3rlpy cql")):
        for t in ("1t", "2t"):
            a, b = med.get(f"{ours_key} {t}"), med.get(f"{theirs} {t}")
            if a and b:
                print(f"  {ours_key} {t} / {theirs} {t}: {a / b:.2f}x")
        for multi in ("x5 stacked", "x5 2 workers"):
            a, b = med.get(f"{ours_key} {multi}"), med.get(f"{theirs} 1t")
            if a and b:
                print(f"  {ours_key} {multi} (seed-updates/s) / {theirs} 1t: {a / b:.2f}x")
    for algo in algos:
        one = med.get(f"{algo} 1t")
        for multi in ("x5 stacked", "x5 2 workers"):
            if one and med.get(f"{algo} {multi}"):
                print(f"  {algo} {multi} / {algo} 1 seed: {med[f'{algo} {multi}'] / one:.2f}x")
    print(json.dumps({"medians": med}), file=sys.stderr)
    if not args.no_profile:
        torch.set_num_threads(1)
        for algo in ("dql", "iql"):
            if algo in algos:
                profile(algo, data)


if __name__ == "__main__":
    main()
