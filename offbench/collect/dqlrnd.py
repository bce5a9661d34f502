"""Collect policies built on online DQN: ``dqlrnd`` (the DIQL paper's explorer), ``expert``
and ``medium``.

- ``dqlrnd``: online DQN trained on env reward + rnd_weight * RND bonus (see
  ``online_dqn``); every transition the explorer experiences is recorded, so the data spans
  its whole learning curve, from near-random to good behaviour.
- ``expert``: DQN trained online (with the RND bonus where it helps, e.g. MountainCar),
  evaluated every ``eval_every`` steps on ``eval_episodes`` greedy episodes; the best
  evaluated checkpoint is rolled out epsilon-greedily (``epsilon``, D4RL-like) for the budget.
- ``medium``: from the same training run, the first evaluated checkpoint whose normalized
  score is within 10 points of half the expert's (D4RL-style early stopping; the closest one
  if none is).

Training for ``expert``/``medium`` is cached under ``$OFFBENCH_HOME/cache/online_dqn/`` keyed by
its recipe, so collecting both quality levels trains once.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from offbench.collect.online_dqn import OnlineDQN, coerce, evaluate, make_config
from offbench.collect.recorder import EpisodeRecorder

# RND weight per env when the caller gives none: the bonus is scaled to unit std, so it is
# comparable to one step of env reward.
RND_WEIGHTS = {"CartPole-v1": 0.1, "MountainCar-v0": 1.0, "Acrobot-v1": 0.1}
# Online training budget of the expert run per env (env steps), as rl-baselines3-zoo's.
EXPERT_TRAIN_STEPS = {"CartPole-v1": 60_000, "MountainCar-v0": 150_000, "Acrobot-v1": 100_000}
EXPERT_RND_WEIGHTS = {"MountainCar-v0": 1.0}
MEDIUM_TOLERANCE = 10.0  # normalized points around half the expert's score


def _dqn_options(rnd_default: float, **given: Any) -> dict[str, Any]:
    opts = {k: v for k, v in given.items() if v is not None}
    opts.setdefault("rnd_weight", rnd_default)
    return opts


def _build(env: gym.Env, seed: int, overrides: dict[str, Any]) -> OnlineDQN:
    cfg = make_config(env.spec.id if env.spec else None, overrides)
    return OnlineDQN(int(np.prod(env.observation_space.shape)), int(env.action_space.n), cfg, seed)


def collect_dqlrnd(
    env: gym.Env,
    steps: int,
    seed: int,
    recorder: EpisodeRecorder,
    on_episode: Callable[[float], None],
    rnd_weight=None, lr=None, gamma=None, hidden=None, batch_size=None, buffer_size=None,
    learning_starts=None, train_freq=None, target_update=None, eps_start=None, eps_end=None,
    eps_fraction=None,
) -> dict:
    """Record every transition of an online DQN + RND explorer trained for ``steps`` steps."""
    env_id = env.spec.id if env.spec else ""
    opts = _dqn_options(RND_WEIGHTS.get(env_id, 0.1), rnd_weight=rnd_weight, lr=lr,
                        gamma=gamma, hidden=hidden, batch_size=batch_size,
                        buffer_size=buffer_size, learning_starts=learning_starts,
                        train_freq=train_freq, target_update=target_update,
                        eps_start=eps_start, eps_end=eps_end, eps_fraction=eps_fraction)
    agent = _build(env, seed, opts)
    agent.run(env, steps, seed, on_transition=recorder.step, on_reset=recorder.reset,
              on_episode=on_episode)
    # No wall times in the recipe: it is stored in the file, whose bytes must be reproducible.
    return {"algorithm_name": "dqlrnd", "dqn": asdict(agent.cfg), "updates": agent.updates}


def train_checkpoints(
    env: gym.Env, seed: int, train_steps: int, eval_every: int, eval_episodes: int,
    overrides: dict[str, Any],
) -> dict[str, Any]:
    """Train online DQN, evaluating as it goes; returns the expert and medium checkpoints.

    Cached by recipe under the store's home, so ``expert`` and ``medium`` share one run.
    """
    from offbench.collect.refscores import normalized, reference_scores

    env_id = env.spec.id
    cfg = make_config(env_id, overrides)
    recipe = {"cache_format": 2, "env_id": env_id, "seed": seed, "train_steps": train_steps,
              "eval_every": eval_every, "eval_episodes": eval_episodes, "dqn": asdict(cfg)}
    path = _cache_path(recipe)
    if path.exists():
        return _select(torch.load(path, weights_only=False))

    refs = reference_scores(env_id)
    agent = _build(env, seed, overrides)
    evals: list[dict[str, Any]] = []
    snapshots: list[dict[str, torch.Tensor]] = []
    eval_seed = 1_000_000 + seed  # disjoint from the training and rollout seeds

    def on_step(t: int) -> bool:
        if t % eval_every:
            return False
        ret = float(evaluate(agent.greedy, env.spec, eval_episodes, eval_seed).mean())
        evals.append({"step": t, "return": ret, "normalized": normalized(ret, refs)})
        snapshots.append({k: v.clone() for k, v in agent.q.state_dict().items()})
        return evals[-1]["normalized"] >= 100.0  # reached the documented reference

    t0 = time.perf_counter()
    agent.run(gym.make(env.spec), train_steps, seed, on_step=on_step)
    if not evals:  # a budget shorter than eval_every still yields one checkpoint
        on_step(0)
    run = {"recipe": recipe, "train_seconds": round(time.perf_counter() - t0, 1),
           "evaluations": evals, "snapshots": snapshots}
    _atomic_save(run, path)
    return _select(run)


def _select(run: dict[str, Any]) -> dict[str, Any]:
    """Expert: the best evaluation (earliest on ties). Medium: D4RL-style early stopping, the
    first evaluation within MEDIUM_TOLERANCE normalized points of half the expert's score
    (the closest one if none is), never after the expert."""
    evals = run["evaluations"]
    score = [e["normalized"] for e in evals]
    best = max(range(len(evals)), key=lambda i: (score[i], -i))
    half = score[best] / 2
    near = [i for i in range(best + 1) if abs(score[i] - half) <= MEDIUM_TOLERANCE]
    medium = near[0] if near else min(range(best + 1), key=lambda i: (abs(score[i] - half), i))
    return {**run,
            "expert": {"state_dict": run["snapshots"][best], **evals[best]},
            "medium": {"state_dict": run["snapshots"][medium], **evals[medium]}}


def _cache_path(recipe: dict) -> Path:
    from offbench.data.store import offbench_home

    key = hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:16]
    return offbench_home() / "cache" / "online_dqn" / f"{key}.pt"


def _atomic_save(obj: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="tmp-", suffix=".pt", dir=path.parent)
    os.close(fd)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _rollout(
    which: str, env: gym.Env, steps: int, seed: int, recorder: EpisodeRecorder,
    on_episode: Callable[[float], None], epsilon: float, train_steps: int, eval_every: int,
    eval_episodes: int, overrides: dict[str, Any],
) -> dict:
    env_id = env.spec.id
    train_steps = train_steps or EXPERT_TRAIN_STEPS.get(env_id, 100_000)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    overrides.setdefault("rnd_weight", EXPERT_RND_WEIGHTS.get(env_id, 0.0))
    trained = train_checkpoints(env, seed, train_steps, eval_every, eval_episodes, overrides)
    agent = _build(env, seed, overrides)
    agent.q.load_state_dict(trained[which]["state_dict"])
    # The rollout's own seed stream: the same checkpoint rolled out twice gives the same data.
    rng = np.random.default_rng([seed, 1])
    obs, _ = env.reset(seed=seed + 1)
    env.action_space.seed(seed + 1)
    recorder.reset(obs)
    ret = 0.0
    for t in range(steps):
        if rng.random() < epsilon:
            action = int(rng.integers(env.action_space.n))
        else:
            action = int(agent.greedy(obs)[0])
        obs, reward, term, trunc, _ = env.step(action)
        recorder.step(action, reward, obs, term, trunc)
        ret += float(reward)
        if term or trunc:
            on_episode(ret)
            ret = 0.0
            obs, _ = env.reset()
            if t + 1 < steps:
                recorder.reset(obs)
    info = trained[which]
    return {
        "algorithm_name": f"dqn-{which}",
        "epsilon": epsilon,
        "checkpoint": {"step": info["step"], "eval_return": info["return"],
                       "eval_normalized": round(info["normalized"], 2),
                       "eval_episodes": eval_episodes},
        "training": {**{k: v for k, v in trained["recipe"].items() if k != "cache_format"},
                     "evaluations": [[e["step"], round(e["return"], 2)]
                                     for e in trained["evaluations"]]},
    }


def collect_expert(
    env: gym.Env, steps: int, seed: int, recorder: EpisodeRecorder,
    on_episode: Callable[[float], None],
    epsilon: float = 0.05, train_steps: int = 0, eval_every: int = 5000, eval_episodes: int = 10,
    rnd_weight=None, lr=None, gamma=None, hidden=None, batch_size=None, buffer_size=None,
    learning_starts=None, train_freq=None, target_update=None, eps_fraction=None, eps_end=None,
) -> dict:
    """Epsilon-greedy rollouts of the best checkpoint of an online DQN run."""
    return _rollout("expert", env, steps, seed, recorder, on_episode, coerce(epsilon, float),
                    coerce(train_steps, int), coerce(eval_every, int), coerce(eval_episodes, int),
                    dict(rnd_weight=rnd_weight, lr=lr, gamma=gamma, hidden=hidden,
                         batch_size=batch_size, buffer_size=buffer_size,
                         learning_starts=learning_starts, train_freq=train_freq,
                         target_update=target_update, eps_fraction=eps_fraction, eps_end=eps_end))


def collect_medium(
    env: gym.Env, steps: int, seed: int, recorder: EpisodeRecorder,
    on_episode: Callable[[float], None],
    epsilon: float = 0.05, train_steps: int = 0, eval_every: int = 5000, eval_episodes: int = 10,
    rnd_weight=None, lr=None, gamma=None, hidden=None, batch_size=None, buffer_size=None,
    learning_starts=None, train_freq=None, target_update=None, eps_fraction=None, eps_end=None,
) -> dict:
    """Rollouts of the first checkpoint that scored about half the expert's normalized score."""
    return _rollout("medium", env, steps, seed, recorder, on_episode, coerce(epsilon, float),
                    coerce(train_steps, int), coerce(eval_every, int), coerce(eval_episodes, int),
                    dict(rnd_weight=rnd_weight, lr=lr, gamma=gamma, hidden=hidden,
                         batch_size=batch_size, buffer_size=buffer_size,
                         learning_starts=learning_starts, train_freq=train_freq,
                         target_update=target_update, eps_fraction=eps_fraction, eps_end=eps_end))
