"""Synthetic run directories in the layout of ``offbench.runs``, with known scores."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from offbench.runs import run_path

SHA_A = "a" * 64
SHA_B = "b" * 64  # "another version" of the same dataset id
DS = "test/synth/cart-v0"
DS2 = "test/synth/grid-v0"
REF = (0.0, 200.0)  # normalized = return / 2


def make_run(
    root: Path,
    algo: str,
    seed: int,
    returns_per_eval: list[float],
    *,
    dataset_id: str = DS,
    sha: str = SHA_A,
    ref: tuple[float, float] | None = REF,
    eval_every: int = 100,
    complete: bool = True,
    updates_per_s: float = 1000.0,
    stacked_seeds: int | None = 1,
    eval_episodes: int = 2,
    precision: str | None = None,
) -> Path:
    """One seed's run whose k-th evaluation has mean return ``returns_per_eval[k]``.

    ``updates_per_s`` is the rate of the (stacked) model it trained in, as summary.json
    records it, beside ``stacked_seeds``; ``precision`` None writes none (a run from
    before bf16: fp32).
    """
    d = run_path(root, dataset_id, algo, seed)
    d.mkdir(parents=True)
    n = eval_every * len(returns_per_eval)
    lo, hi = ref if ref else (None, None)
    config = {
        "algo": algo,
        "config": {"seed": seed, "num_updates": n, "eval_every": eval_every,
                   "eval_episodes": eval_episodes, "gamma": 0.99},
        "dataset": {"id": dataset_id, "sha256": sha, "env_id": "CartPole-v1",
                    "ref_min_score": lo, "ref_max_score": hi,
                    "ref_min_source": "synthetic random", "ref_max_source": "synthetic expert"},
        "protocol": {"eval_every": eval_every, "eval_episodes": eval_episodes,
                     "policy": "greedy", **({"precision": precision} if precision else {})},
        "offbench_version": "0.1.0",
        "git_commit": "c0ffee",
    }
    (d / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True))
    lines = []
    for k, ret in enumerate(returns_per_eval):
        norm = None if ref is None else 100.0 * (ret - lo) / (hi - lo)
        lines.append(json.dumps({"update": eval_every * (k + 1), "returns": [ret - 1, ret + 1],
                                 "mean_return": ret, "normalized": norm}))
    (d / "evals.jsonl").write_text("\n".join(lines) + "\n")
    (d / "metrics.jsonl").write_text(json.dumps({"update": n, "loss": 0.5}) + "\n")
    if complete:
        final = returns_per_eval[-1]
        summary = {
            "status": "complete", "algo": algo, "dataset_id": dataset_id,
            "dataset_sha256": sha, "seed": seed, "num_updates": n,
            "final_return": final,
            "final_normalized": None if ref is None else 100.0 * (final - lo) / (hi - lo),
            "updates_per_s": updates_per_s,
            "train_time_s": n / updates_per_s, "wall_time_s": n / updates_per_s,
        }
        if stacked_seeds is not None:  # None: a summary from before stacking was recorded
            summary.update(stacked_seeds=stacked_seeds,
                           seed_updates_per_s=updates_per_s * stacked_seeds)
        (d / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True))
    return d


def make_board(root: Path) -> dict[str, list[float]]:
    """Two algorithms x 5 seeds on DS (plus one incomplete and one wrong-sha run) and one
    algorithm on DS2. Returns the final normalized scores of the included DS runs."""
    finals = {"dql": [20.0, 40.0, 60.0, 80.0, 100.0], "diql": [50.0, 70.0, 90.0, 110.0, 190.0]}
    for algo, scores in finals.items():
        for seed, final_ret in enumerate(scores):
            # normalized = return / 2; a rising curve that ends at the final score
            make_run(root, algo, seed, [0.0, final_ret / 2.0, final_ret])
    make_run(root, "dql", 5, [0.0, 10.0], complete=False)  # incomplete: no summary.json
    make_run(root, "diql", 7, [400.0, 400.0, 400.0], sha=SHA_B)  # trained on other data
    make_run(root, "dql", 0, [-50.0, -20.0], dataset_id=DS2, ref=None)
    make_run(root, "dql", 1, [-40.0, -10.0], dataset_id=DS2, ref=None)
    return {algo: [s / 2.0 for s in scores] for algo, scores in finals.items()}


EXPECTED_SHA = {DS: SHA_A, DS2: SHA_A}


GRID_DS = "test/gridworld/partial-v0"


def write_grid_dataset(dataset_id: str = GRID_DS, coverage: float = 0.6, repeats: int = 3,
                       seed: int = 0) -> tuple[str, np.ndarray]:
    """One-step episodes over a random subset of the grid's (state, action) pairs.

    Returns the id and the (decision states, actions) mask of the pairs included.
    """
    from offbench.collect.recorder import EpisodeRecorder
    from offbench.data import store
    from offbench.envs import GRIDWORLD_ID, GridWorldEnv

    env = GridWorldEnv()
    nxt, reward, terminal = env.transition_table()
    states = env.decision_states()
    rng = np.random.default_rng(seed)
    mask = rng.random((states.size, 4)) < coverage
    rec = EpisodeRecorder()
    for _ in range(repeats):
        for i, a in zip(*np.nonzero(mask), strict=True):
            s = states[i]
            rec.reset(env.state_to_obs(s))
            t = nxt[s, a]
            rec.step(a, reward[s, a], env.state_to_obs(t), bool(terminal[t]), not terminal[t])
    store.write_dataset(
        dataset_id, rec.arrays(), observation_space=env.observation_space,
        action_space=env.action_space,
        metadata={"env_id": GRIDWORLD_ID, "ref_min_score": -100.0,
                  "ref_max_score": env.optimal_return()},
    )
    return dataset_id, mask
