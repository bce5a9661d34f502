"""Does ``torch.compile`` pay on CPU? Eager against compiled DQL updates, same process.

    python bench/compile.py [--rounds 3] [--updates 1000]

The configuration of bench/train.py (CartPole-v1, 100k random transitions, batch 256,
2x256 MLP, Adam 3e-4, one thread). Compiled: the loss (target and online forwards,
TD error; AOTAutograd derives the backward) and, in the second variant, ``Adam.step``.
Prints the steady-state updates/s of each (median of interleaved rounds, best of 5
blocks within a round, as bench/train.py) and the first call's compile time, which a
run pays once per process. offbench ships no compile path because this has not paid.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train import BATCH, _config, cartpole_random, rates, transitions  # noqa: E402

from offbench.agents.base import pick, td_loss  # noqa: E402
from offbench.agents.dql import dql_target  # noqa: E402
from offbench.agents.nets import polyak_update  # noqa: E402


def loss_fn(agent, batch):
    with torch.no_grad():
        q_next = agent.q_target(batch.next_obs).amax(-1)
        y = dql_target(batch.rewards, batch.terminated, agent.config.gamma, q_next)
    q = pick(agent.q(batch.obs), batch.actions)
    return td_loss(q, y)


def measure(data, variant: str, updates: int, warmup: int) -> tuple[dict[str, float], float]:
    """(rates, seconds of the first update) for 'eager', 'loss' or 'loss+adam'."""
    torch.set_flush_denormal(True)
    cls, cfg = _config("dql")
    torch.manual_seed(0)
    agent, gen = cls(cfg, 4, 2), torch.Generator().manual_seed(0)
    loss_of = loss_fn if variant == "eager" else torch.compile(loss_fn, dynamic=False)
    opt = torch.optim.Adam(agent.q.parameters(), lr=cfg.lr, fused=True)
    step = torch.compile(opt.step) if variant == "loss+adam" else opt.step
    params = (list(agent.q_target.parameters()), list(agent.q.parameters()))

    def update():
        loss = loss_of(agent, data.sample(BATCH, gen))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        step()
        polyak_update(*params, cfg.tau_polyak)
        return loss

    start = time.perf_counter()
    update()
    first = time.perf_counter() - start
    for _ in range(warmup):
        update()
    stamps, blocks = [time.perf_counter()], 5
    for _ in range(blocks):
        for _ in range(updates // blocks):
            loss = update()
        float(loss)
        stamps.append(time.perf_counter())
    return rates(stamps, updates // blocks, blocks), first


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--updates", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=300)
    args = p.parse_args()
    torch.set_num_threads(1)
    data = transitions(cartpole_random())
    variants = ("eager", "loss", "loss+adam")
    best: dict[str, list[float]] = {v: [] for v in variants}
    first: dict[str, float] = {}
    for r in range(args.rounds):
        print(f"round {r + 1}/{args.rounds}", file=sys.stderr, flush=True)
        for v in variants:
            rate, seconds = measure(data, v, args.updates, args.warmup)
            best[v].append(rate["best"])
            first.setdefault(v, seconds)  # round 1: a cold compile (later rounds hit caches)
    print(f"DQL updates/s, torch {torch.__version__}, 1 thread, median of {args.rounds} rounds")
    eager = statistics.median(best["eager"])
    for v in variants:
        med = statistics.median(best[v])
        print(f"  {v:<10} {med:6.0f} updates/s  {med / eager:5.2f}x eager   "
              f"first update {first[v]:5.1f} s (compile included; a warm inductor cache shortens it)")


if __name__ == "__main__":
    main()
