"""Runs inside d3rlpy's own venv (see bench/README.md); never imported by offbench.

    scratch/d3rlpy-venv/bin/python bench/d3rlpy_runner.py train --data X.npz --algo dqn
    scratch/d3rlpy-venv/bin/python bench/d3rlpy_runner.py eval --episodes 100
    scratch/d3rlpy-venv/bin/python bench/d3rlpy_runner.py fit --data X.npz --algo dqn \
        --seeds 0,2,4 --updates 10000 --eval-every 500 --episodes 10 --env CartPole-v1

``--algo`` is ``dqn``, ``cql`` (DiscreteCQL, alpha 1) or ``bcq`` (DiscreteBCQ with offbench's
bcq settings: threshold 0.3, logit penalty 0.01, an imitation net of its own).

``train`` times ``fit`` on the arrays offbench exported (same batch, 2x256 MLP, Adam
lr 3e-4) and prints one JSON line {"updates_per_s": ...}; ``eval`` times d3rlpy's own
evaluator (``evaluate_qlearning_with_environment``) on CartPole-v1 and prints
{"env_steps_per_s": ...}; ``fit`` is a user's whole job for ``bench/e2e.py``: one
``fit`` per seed, one after another, with an ``EnvironmentEvaluator`` every
``--eval-every`` steps, and prints {"seeds": [...], "first_update_at": ...} (each seed's
final and every evaluation's return).
Standard library + d3rlpy only: offbench is not installed here.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

# offbench's bcq defaults: threshold 0.3, logit penalty 1e-2 (the BCQ authors' code; d3rlpy's
# own beta is 0.5) and an imitation MLP of its own (d3rlpy shares Q's hidden layers by default).
BCQ = {"action_flexibility": 0.3, "beta": 0.01, "share_encoder": False}


def build(algo: str, batch: int, hidden: list[int], lr: float, dataset, threads: int,
          target_every: int | None = None):
    """d3rlpy's DQN, DiscreteCQL or DiscreteBCQ with offbench's network and optimizer;
    ``target_every`` replaces d3rlpy's default hard-copy interval (8000 updates)."""
    import d3rlpy
    import torch

    torch.set_num_threads(threads)
    common = {
        "batch_size": batch,
        "learning_rate": lr,
        "optim_factory": d3rlpy.optimizers.AdamFactory(),
        "encoder_factory": d3rlpy.models.VectorEncoderFactory(hidden_units=hidden),
        "gamma": 0.99,
    }
    if target_every is not None:
        common["target_update_interval"] = target_every
    if algo == "dqn":
        config = d3rlpy.algos.DQNConfig(**common)
    elif algo == "bcq":
        config = d3rlpy.algos.DiscreteBCQConfig(**BCQ, **common)
    else:
        config = d3rlpy.algos.DiscreteCQLConfig(alpha=1.0, **common)
    model = config.create(device="cpu:0")
    model.build_with_dataset(dataset)
    return model


def mdp_dataset(path: str):
    import d3rlpy

    arrays = np.load(path)
    return d3rlpy.dataset.MDPDataset(
        observations=arrays["observations"], actions=arrays["actions"].astype(np.int64),
        rewards=arrays["rewards"], terminals=arrays["terminations"],
        timeouts=arrays["truncations"], action_space=d3rlpy.constants.ActionSpace.DISCRETE,
        action_size=int(arrays["num_actions"]),
    )


def fit(model, dataset, steps: int) -> list[float]:
    """Run ``fit`` for ``steps`` updates; the time before it and after each update."""
    import d3rlpy

    stamps = [time.perf_counter()]
    model.fit(dataset, n_steps=steps, n_steps_per_epoch=steps, show_progress=False,
              logger_adapter=d3rlpy.logging.NoopAdapterFactory(), save_interval=10**9,
              callback=lambda *_: stamps.append(time.perf_counter()))
    stamps.append(time.perf_counter())  # fit's own epilogue counts against the last block
    return stamps


def train(args) -> dict:
    dataset = mdp_dataset(args.data)
    model = build(args.algo, args.batch, args.hidden, args.lr, dataset, args.threads)
    fit(model, dataset, args.warmup)  # first steps allocate and warm the allocator
    stamps = fit(model, dataset, args.updates)
    # One stamp per update (the callback runs after each); the last update ends when fit
    # returns. Blocks of equal update counts, as bench/train.py times offbench's loop.
    n = args.updates
    stamps = stamps[:n] + [stamps[-1]]
    edges = [round(i * n / args.blocks) for i in range(args.blocks + 1)]
    best = max((b - a) / (stamps[b] - stamps[a])
               for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a)
    return {"algo": args.algo, "updates_per_s": n / (stamps[-1] - stamps[0]),
            "best_block_updates_per_s": best, "threads": args.threads}


def balancing_weights(linears) -> None:
    """Set a 3-layer ReLU MLP to Q(s, 0) = 0, Q(s, 1) = theta + theta_dot: a policy that
    balances CartPole for about 480 steps, so episodes are as long as a trained agent's.
    bench/eval.py gives offbench's network the same weights."""
    import torch

    first, middle, last = linears
    with torch.no_grad():
        for layer in linears:
            layer.weight.zero_()
            layer.bias.zero_()
        first.weight[0, 2:4] = 1.0
        first.weight[1, 2:4] = -1.0
        middle.weight[0, 0] = middle.weight[1, 1] = 1.0
        last.weight[1, 0], last.weight[1, 1] = 1.0, -1.0


def evaluate(args) -> dict:
    import gymnasium as gym
    from d3rlpy.metrics import evaluate_qlearning_with_environment

    class Count(gym.Wrapper):
        steps = 0

        def step(self, action):
            Count.steps += 1
            return self.env.step(action)

    import d3rlpy
    import torch

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    n = 2000
    dataset = d3rlpy.dataset.MDPDataset(
        observations=rng.standard_normal((n, 4)).astype(np.float32),
        actions=rng.integers(0, 2, n), rewards=np.ones(n, np.float32),
        terminals=(np.arange(n) % 100 == 99).astype(np.float32),
        action_space=d3rlpy.constants.ActionSpace.DISCRETE, action_size=2,
    )
    model = build("dqn", 256, args.hidden, 3e-4, dataset, args.threads)
    balancing_weights([m for m in model.impl.modules.q_funcs[0].modules()
                       if isinstance(m, torch.nn.Linear)])
    env = Count(gym.make("CartPole-v1"))
    env.reset(seed=0)
    evaluate_qlearning_with_environment(model, env, n_trials=2)  # warm-up
    Count.steps = 0
    start = time.perf_counter()
    evaluate_qlearning_with_environment(model, env, n_trials=args.episodes)
    seconds = time.perf_counter() - start
    return {"env_steps_per_s": Count.steps / seconds, "env_steps": Count.steps,
            "episodes": args.episodes, "seconds": seconds}


def fit_seeds(args) -> dict:
    """One full ``fit`` per seed with its evaluations, as a d3rlpy user runs a seed sweep."""
    import d3rlpy
    import gymnasium as gym

    dataset = mdp_dataset(args.data)
    first: list[float] = []  # wall-clock time of the first update, for the fixed cost

    def stamp(*_):
        if not first:
            first.append(time.time())

    out = []
    for seed in (int(s) for s in args.seeds.split(",")):
        start = time.perf_counter()
        d3rlpy.seed(seed)
        model = build(args.algo, args.batch, args.hidden, args.lr, dataset, args.threads,
                      args.target_every)
        env = gym.make(args.env)
        env.reset(seed=seed)
        results = model.fit(
            dataset, n_steps=args.updates, n_steps_per_epoch=args.eval_every,
            show_progress=False, logger_adapter=d3rlpy.logging.NoopAdapterFactory(),
            save_interval=10**9, callback=stamp,
            evaluators={"environment": d3rlpy.metrics.EnvironmentEvaluator(
                env, n_trials=args.episodes)})
        returns = [float(metrics["environment"]) for _, metrics in results]
        out.append({"seed": seed, "final_return": returns[-1], "returns": returns,
                    "evaluations": len(results), "fit_s": time.perf_counter() - start})
    return {"algo": args.algo, "seeds": out, "first_update_at": first[0] if first else None}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=("train", "eval", "fit"))
    p.add_argument("--data")
    p.add_argument("--algo", choices=("dqn", "cql", "bcq"), default="dqn")
    p.add_argument("--updates", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--hidden", type=lambda s: [int(x) for x in s.split(",")], default=[256, 256])
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--blocks", type=int, default=5, help="timed blocks for the best-block rate")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seeds", default="0", help="fit: seeds to run one after another")
    p.add_argument("--eval-every", type=int, default=500, help="fit: steps per epoch")
    p.add_argument("--env", default="CartPole-v1", help="fit: the env to evaluate on")
    p.add_argument("--target-every", type=int, default=None,
                   help="updates between hard target copies (default: d3rlpy's, 8000)")
    args = p.parse_args()
    modes = {"train": train, "eval": evaluate, "fit": fit_seeds}
    print(json.dumps(modes[args.mode](args)), flush=True)


if __name__ == "__main__":
    main()
