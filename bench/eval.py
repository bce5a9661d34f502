"""Env steps/s of greedy evaluation: offbench's vector-env evaluator against d3rlpy's.

    python bench/eval.py [--rounds 3] [--episodes 100] [--d3rlpy scratch/d3rlpy-venv/bin/python]

Both sides act greedily with the same 2x256 Q network on CartPole-v1, its weights set
to a balancing rule (``d3rlpy_runner.balancing_weights``: episodes of a trained agent's
length, about 480 steps, rather than a fresh net's 10), and count only the steps of the episodes they score (our vector env keeps stepping
finished sub-envs; those steps are not counted). Ours runs the training loop's
protocol (10 episodes per evaluation, one vector env), one seed and five stacked
seeds (50 sub-envs); d3rlpy runs ``evaluate_qlearning_with_environment`` (one env,
one episode at a time). Rounds are interleaved; medians printed. A figure, never a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from offbench.agents import get_algo, make_config
from offbench.agents.batched import stacked_agent
from offbench.envs.evaluate import evaluate, evaluate_stacked, make_eval_env

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from d3rlpy_runner import balancing_weights  # noqa: E402  (pure torch, no d3rlpy needed)


def balance(agent, seeds: int) -> None:
    layers = [m for m in agent.q.modules() if hasattr(m, "weight")]
    if seeds == 1:
        balancing_weights(layers)
        return
    for s in range(seeds):  # the same rule in every seed's slice
        views = [type("L", (), {"weight": m.weight[s], "bias": m.bias[s]})() for m in layers]
        balancing_weights(views)


def ours(episodes: int, per_eval: int = 10, seeds: int = 1) -> tuple[float, float]:
    """(env steps/s, mean episode length) over ``episodes`` episodes per seed."""
    cls = get_algo("dql")
    configs = [make_config(cls, {"seed": s}) for s in range(seeds)]
    if seeds == 1:
        torch.manual_seed(0)
        agent = cls(configs[0], 4, 2)
    else:
        agent = stacked_agent(cls, configs, 4, 2).agent
    balance(agent, seeds)
    envs = make_eval_env("CartPole-v1", per_eval * seeds)
    base = [1_000_000 + 1000 * s for s in range(seeds)]

    def one(k):
        if seeds == 1:
            return [evaluate(agent, envs, base[0] + k * per_eval)]
        return evaluate_stacked(agent, envs, [b + k * per_eval for b in base])

    one(0)  # warm-up
    steps, start = 0.0, time.perf_counter()
    for k in range(episodes // per_eval):
        # CartPole pays +1 per step, so a return is the episode's length
        steps += sum(sum(r) for r in one(k))
    seconds = time.perf_counter() - start
    envs.close()
    return steps / seconds, steps / (episodes * seeds)


def d3rlpy(python: str, episodes: int) -> dict | None:
    res = subprocess.run([python, str(ROOT / "bench" / "d3rlpy_runner.py"), "eval",
                          "--episodes", str(episodes)], capture_output=True, text=True)
    if res.returncode != 0:
        print("d3rlpy eval failed:", res.stderr.strip().splitlines()[-1:], file=sys.stderr)
        return None
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--d3rlpy", default=str(ROOT / "scratch" / "d3rlpy-venv" / "bin" / "python"))
    args = p.parse_args()
    torch.set_num_threads(1)
    have_d3 = args.d3rlpy != "none" and Path(args.d3rlpy).exists()
    fig: dict[str, list[float]] = {}
    lengths: dict[str, float] = {}
    for r in range(args.rounds):
        print(f"round {r + 1}/{args.rounds}", file=sys.stderr, flush=True)
        for label, seeds in (("offbench 1 seed (10 sub-envs)", 1),
                             ("offbench 5 stacked seeds (50 sub-envs)", 5)):
            sps, length = ours(args.episodes, seeds=seeds)
            fig.setdefault(label, []).append(sps)
            lengths[label] = length
        if have_d3:
            res = d3rlpy(args.d3rlpy, args.episodes)
            if res:
                label = "d3rlpy evaluate_qlearning_with_environment"
                fig.setdefault(label, []).append(res["env_steps_per_s"])
                lengths[label] = res["env_steps"] / res["episodes"]
    med = {k: statistics.median(v) for k, v in fig.items()}
    print(f"CartPole-v1 greedy evaluation, 2x256 Q net set to balance, {args.episodes} episodes per "
          f"seed, 1 thread; median of {args.rounds} interleaved rounds")
    print(f"{'evaluator':<44}{'env steps/s':>12}{'ep. length':>11}")
    for k, v in med.items():
        print(f"{k:<44}{v:12.0f}{lengths[k]:11.1f}")
    d3 = med.get("d3rlpy evaluate_qlearning_with_environment")
    if d3:
        for k, v in med.items():
            if k.startswith("offbench"):
                print(f"  {k} / d3rlpy: {v / d3:.1f}x")


if __name__ == "__main__":
    main()
