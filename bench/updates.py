"""Updates per second of every built-in agent: batch 256, 2x256 MLP, CartPole-sized data.

    python bench/updates.py [--updates 500] [--threads 1] [--algos dql,cql,iql,diql,bc]

Measures what the train loop does per update (one on-device batch gather plus
``agent.update``), after a warm-up, on one torch thread by default. A figure, never a test.
"""

from __future__ import annotations

import argparse
import time

import torch

from offbench.agents import ALGOS, get_algo, make_config
from offbench.agents.base import Transitions


def cartpole_like(n: int = 50_000, seed: int = 0) -> Transitions:
    g = torch.Generator().manual_seed(seed)
    return Transitions(
        obs=torch.randn(n, 4, generator=g), actions=torch.randint(0, 2, (n,), generator=g),
        rewards=torch.ones(n), next_obs=torch.randn(n, 4, generator=g),
        terminated=(torch.rand(n, generator=g) < 0.02).float(),
    )


def measure(algo: str, data: Transitions, updates: int, repeats: int = 3) -> float:
    cls = get_algo(algo)
    cfg = make_config(cls, {"batch_size": 256, "hidden": (256, 256), "rnd_updates": 10}
                      if algo == "diql" else {"batch_size": 256, "hidden": (256, 256)})
    torch.manual_seed(0)
    agent = cls(cfg, 4, 2)
    gen = torch.Generator().manual_seed(0)
    if callable(getattr(agent, "pretrain", None)):
        agent.pretrain(data, gen)
    for _ in range(50):
        agent.update(data.sample(256, gen))
    best = 0.0
    for _ in range(repeats):  # best of a few: other load on a shared machine only slows down
        t = time.perf_counter()
        last = None
        for _ in range(updates):
            last = agent.update(data.sample(256, gen))
        float(last["loss"])  # one sync, as the loop does at a log point
        best = max(best, updates / (time.perf_counter() - t))
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=500)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--algos", default=",".join(ALGOS))
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as offbench.train does: denormal Adam moments are slow
    data = cartpole_like()
    print(f"torch {torch.__version__}, {args.threads} thread(s), batch 256, 2x256 MLP, obs 4, "
          f"2 actions, best of 3 x {args.updates} updates")
    for algo in args.algos.split(","):
        print(f"{algo:>5}: {measure(algo, data, args.updates):7.0f} updates/s", flush=True)


if __name__ == "__main__":
    main()
