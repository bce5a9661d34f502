"""Collect policies built on online DQN: ``dqlrnd`` (the DIQL paper's explorer), ``expert``
and ``medium``.

- ``dqlrnd``: online DQN trained on env reward + rnd_weight * RND bonus (see
  ``online_dqn``); every transition the explorer experiences is recorded, so the data spans
  its whole learning curve, from near-random to good behaviour.
- ``expert``: DQN trained online (with the RND bonus where it helps, e.g. MountainCar),
  evaluated every ``eval_every`` steps on ``eval_episodes`` greedy episodes (the shared
  evaluator, on the run's evaluation seeds); the best evaluated checkpoint is rolled out
  epsilon-greedily (``epsilon``, D4RL-like) for the budget.
- ``medium``: from the same training run, the first evaluated checkpoint whose normalized
  score is within 10 points of half the expert's (D4RL-style early stopping; the closest one
  if none is).

Training for ``expert``/``medium`` is cached under ``$OFFBENCH_HOME/cache/online_dqn/`` keyed by
its recipe, so collecting both quality levels trains once. A long run (MinAtar's) is trained
in pieces (``train_checkpoints(..., piece_steps=N)``): each piece saves the whole loop's state
beside the cache entry, and the next one goes on from it, to the same bytes as one run.

Where the expert reference is the measured expert itself (MinAtar, ``measured_expert``), the
run cannot stop at a reference it does not have yet: it trains its whole budget, scores its
evaluations against its own best one, and measures the expert checkpoint's greedy return over
``EXPERT_EPISODES`` episodes, which ``refscores`` records as the game's ``ref_max_score``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from offbench.collect.online_dqn import DQNConfig, OnlineDQN, dql_agent, greedy
from offbench.collect.options import PolicyOptions, require_range, takes
from offbench.collect.recorder import EpisodeRecorder
from offbench.collect.refscores import (
    EXPERT_EPISODES,
    measured_expert,
    normalized,
    random_return,
    reference_scores,
)
from offbench.data.store import offbench_home
from offbench.envs.evaluate import eval_seed, evaluate, make_eval_env
from offbench.fs import atomic_write

# Online training budget of the expert run per env (env steps), as rl-baselines3-zoo's.
EXPERT_TRAIN_STEPS = {"CartPole-v1": 60_000, "MountainCar-v0": 150_000, "Acrobot-v1": 100_000,
                      "LunarLander-v3": 100_000}
EXPERT_RND_WEIGHTS = {"MountainCar-v0": 1.0}
for _game in ("Asterix", "Breakout", "Freeway", "Seaquest", "SpaceInvaders"):
    EXPERT_TRAIN_STEPS[f"offbench/MinAtar-{_game}-v0"] = 2_000_000
MEDIUM_TOLERANCE = 10.0  # normalized points around half the expert's score
CACHE_FORMAT = 3  # 3: evaluations on envs.evaluate's eval_seed(seed)


@takes(DQNConfig)
def collect_dqlrnd(
    env: gym.Env, steps: int, seed: int, recorder: EpisodeRecorder,
    on_episode: Callable[[float], None], cfg: DQNConfig,
) -> dict:
    """Record every transition of an online DQN + RND explorer trained for ``steps`` steps."""
    learner = OnlineDQN.for_env(env, cfg, seed)
    learner.run(env, steps, seed, on_transition=recorder.step, on_reset=recorder.reset,
                on_episode=on_episode)
    # No wall times in the recipe: it is stored in the file, whose bytes must be reproducible.
    return {"algorithm_name": "dqlrnd", "dqn": cfg.recorded(), "updates": learner.updates}


@dataclass
class LevelOptions(PolicyOptions):
    """Options of ``expert`` and ``medium``: the rollout's, the training run's, and the DQN's."""

    epsilon: float = 0.05
    train_steps: int = 0  # 0: the env's EXPERT_TRAIN_STEPS (100000 for other envs)
    eval_every: int = 5000
    eval_episodes: int = 10
    dqn: DQNConfig = field(default_factory=DQNConfig)

    def __post_init__(self) -> None:
        require_range("epsilon", self.epsilon, 0.0, 1.0)
        require_range("train_steps", self.train_steps, 0, 1e9)
        require_range("eval_every", self.eval_every, 1, 1e12)
        require_range("eval_episodes", self.eval_episodes, 1, 1000)

    @classmethod
    def known(cls) -> dict[str, Any]:
        own = {f.name: f.default for f in dataclasses.fields(cls) if f.name != "dqn"}
        return {**own, **DQNConfig.known()}

    @classmethod
    def resolve(cls, env_id: str, given: dict[str, Any]) -> LevelOptions:
        own = {k: v for k, v in given.items() if k in cls.__dataclass_fields__}
        dqn = DQNConfig.for_env(env_id, {k: v for k, v in given.items() if k not in own},
                                EXPERT_RND_WEIGHTS.get(env_id, 0.0))
        opts = cls(**own, dqn=dqn)
        if not opts.train_steps:
            opts.train_steps = EXPERT_TRAIN_STEPS.get(env_id, 100_000)
        return opts

    def replay_bytes(self, obs_bytes: int, steps: int) -> int:
        return self.dqn.replay_bytes(obs_bytes, self.train_steps)


def _obs_dim(env: gym.Env) -> int:
    return int(np.prod(env.observation_space.shape))


def training_recipe(env_id: str, seed: int, opts: LevelOptions) -> dict[str, Any]:
    """What the expert/medium training run depends on: its cache key."""
    return {"cache_format": CACHE_FORMAT, "env_id": env_id, "seed": seed,
            "train_steps": opts.train_steps, "eval_every": opts.eval_every,
            "eval_episodes": opts.eval_episodes, "dqn": opts.dqn.recorded()}


class _Training:
    """An online DQN run with its evaluations, as a piece of it leaves it."""

    def __init__(self, env: gym.Env, seed: int, opts: LevelOptions) -> None:
        env_id = env.spec.id
        self.seed, self.opts, self.seconds = seed, opts, 0.0
        self.env = gym.make(env.spec)
        self.learner = OnlineDQN.for_env(self.env, opts.dqn, seed)
        self.refs = None if measured_expert(env_id) else reference_scores(env_id)
        self.eval_envs = make_eval_env(env_id, opts.eval_episodes, **(env.spec.kwargs or {}))
        self.evals: list[dict[str, Any]] = []
        self.snapshots: list[dict[str, torch.Tensor]] = []

    def on_step(self, t: int) -> bool:
        if t % self.opts.eval_every:
            return False
        agent = self.learner.agent
        ret = float(np.mean(evaluate(agent, self.eval_envs, eval_seed(self.seed))))
        score = None if self.refs is None else normalized(ret, self.refs)
        self.evals.append({"step": t, "return": ret, "normalized": score})
        self.snapshots.append({k: v.clone() for k, v in agent.q.state_dict().items()})
        return score is not None and score >= 100.0  # reached the documented reference

    def state(self) -> dict[str, Any]:
        return {"learner": self.learner.checkpoint(), "env": pickle.dumps(self.env),
                "evals": self.evals, "snapshots": self.snapshots, "seconds": self.seconds}

    def restore(self, state: dict[str, Any]) -> None:
        self.learner.restore(state["learner"])
        self.env = pickle.loads(state["env"])
        self.evals, self.snapshots = state["evals"], state["snapshots"]
        self.seconds = state["seconds"]

    def train(self, piece_steps: int | None) -> bool:
        """Train ``piece_steps`` more env steps (None: to the end); True when finished."""
        t0, learner = time.perf_counter(), self.learner
        stop = None if piece_steps is None else learner.t + piece_steps
        done = learner.run(self.env, self.opts.train_steps, self.seed, on_step=self.on_step,
                           stop_at=stop)
        self.seconds += time.perf_counter() - t0
        if done and not self.evals:  # a budget shorter than eval_every still yields one
            self.on_step(0)
        return done


def train_checkpoints(env: gym.Env, seed: int, opts: LevelOptions,
                      piece_steps: int | None = None) -> dict[str, Any] | None:
    """Train online DQN, evaluating as it goes; returns the expert and medium checkpoints.

    Cached by recipe under the store's home, so ``expert`` and ``medium`` share one run. With
    ``piece_steps``, trains at most that many env steps from where the last piece stopped
    and returns None while the run is unfinished.
    """
    recipe = training_recipe(env.spec.id, seed, opts)
    path = _cache_path(recipe)
    if path.exists():
        return _select(torch.load(path, weights_only=True))
    partial = path.with_suffix(".partial.pt")
    run = _Training(env, seed, opts)
    try:
        if partial.exists():  # our own file: it holds the pickled env and numpy arrays
            run.restore(torch.load(partial, weights_only=False))
        if not run.train(piece_steps):
            atomic_write(partial, lambda f: torch.save(run.state(), f))
            return None
    finally:
        run.eval_envs.close()
    result = {"recipe": recipe, "train_seconds": round(run.seconds, 1),
              "evaluations": run.evals, "snapshots": run.snapshots}
    if run.refs is None:
        result["expert_reference"] = _measure_expert(env, seed, opts, _select(result))
    atomic_write(path, lambda f: torch.save(result, f))
    partial.unlink(missing_ok=True)
    return _select(result)


def training_progress(env: gym.Env, seed: int, opts: LevelOptions) -> int | None:
    """Env steps a pieced run has taken (``opts.train_steps`` once finished; None: none)."""
    path = _cache_path(training_recipe(env.spec.id, seed, opts))
    if path.exists():
        return opts.train_steps
    partial = path.with_suffix(".partial.pt")
    return int(torch.load(partial, weights_only=False)["learner"]["t"]) if partial.exists() \
        else None


def _measure_expert(env: gym.Env, seed: int, opts: LevelOptions, picked: dict[str, Any]
                    ) -> dict[str, Any]:
    """The expert checkpoint's greedy return over EXPERT_EPISODES evaluation episodes."""
    policy = _policy(env, opts, picked["expert"]["state_dict"])
    envs = make_eval_env(env.spec.id, EXPERT_EPISODES, **(env.spec.kwargs or {}))
    try:
        returns = evaluate(policy, envs, eval_seed(seed))
    finally:
        envs.close()
    return {"return": float(np.mean(returns)), "std": float(np.std(returns)),
            "episodes": EXPERT_EPISODES, "first_env_seed": eval_seed(seed),
            "step": picked["expert"]["step"]}


def _policy(env: gym.Env, opts: LevelOptions, state_dict: dict[str, torch.Tensor]):
    policy = dql_agent(opts.dqn, _obs_dim(env), int(env.action_space.n),
                       tuple(env.observation_space.shape))
    policy.q.load_state_dict(state_dict)
    return policy


def _select(run: dict[str, Any]) -> dict[str, Any]:
    """Expert: the best evaluation (earliest on ties). Medium: D4RL-style early stopping, the
    first evaluation within MEDIUM_TOLERANCE normalized points of half the expert's score
    (the closest one if none is), never after the expert."""
    evals = run["evaluations"]
    score = _scores(run)
    best = max(range(len(evals)), key=lambda i: (score[i], -i))
    half = score[best] / 2
    near = [i for i in range(best + 1) if abs(score[i] - half) <= MEDIUM_TOLERANCE]
    medium = near[0] if near else min(range(best + 1), key=lambda i: (abs(score[i] - half), i))
    return {**run,
            "expert": {"state_dict": run["snapshots"][best], **evals[best]},
            "medium": {"state_dict": run["snapshots"][medium], **evals[medium]}}


def _scores(run: dict[str, Any]) -> list[float]:
    """The evaluations' normalized scores; against the run's own best evaluation where the
    expert reference is the measured expert (and so not known while training)."""
    evals = run["evaluations"]
    if all(e["normalized"] is not None for e in evals):
        return [e["normalized"] for e in evals]
    refs = {"ref_min_score": random_return(run["recipe"]["env_id"]),
            "ref_max_score": max(e["return"] for e in evals)}
    if refs["ref_max_score"] <= refs["ref_min_score"]:  # nothing learned: no scale to use
        refs["ref_max_score"] = refs["ref_min_score"] + 1.0
    return [normalized(e["return"], refs) for e in evals]


def _cache_path(recipe: dict) -> Path:
    key = hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:16]
    return offbench_home() / "cache" / "online_dqn" / f"{key}.pt"


def _rollout(which: str, env: gym.Env, steps: int, seed: int, recorder: EpisodeRecorder,
             on_episode: Callable[[float], None], opts: LevelOptions) -> dict:
    trained = train_checkpoints(env, seed, opts)
    policy = _policy(env, opts, trained[which]["state_dict"])
    # The rollout's own seed stream: the same checkpoint rolled out twice gives the same data.
    rng = np.random.default_rng([seed, 1])
    obs, _ = env.reset(seed=seed + 1)
    env.action_space.seed(seed + 1)
    recorder.reset(obs)
    ret = 0.0
    for t in range(steps):
        if rng.random() < opts.epsilon:
            action = int(rng.integers(env.action_space.n))
        else:
            action = greedy(policy, obs)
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
    score = _scores(trained)[
        [e["step"] for e in trained["evaluations"]].index(info["step"])]
    extra = ({"expert_reference": trained["expert_reference"]}
             if "expert_reference" in trained else {})
    return {
        "algorithm_name": f"dqn-{which}",
        "epsilon": opts.epsilon,
        "checkpoint": {"step": info["step"], "eval_return": info["return"],
                       "eval_normalized": round(score, 2),
                       "eval_episodes": opts.eval_episodes},
        "training": {**{k: v for k, v in trained["recipe"].items() if k != "cache_format"},
                     "evaluations": [[e["step"], round(e["return"], 2)]
                                     for e in trained["evaluations"]]},
        **extra,
    }


@takes(LevelOptions)
def collect_expert(env: gym.Env, steps: int, seed: int, recorder: EpisodeRecorder,
                   on_episode: Callable[[float], None], opts: LevelOptions) -> dict:
    """Epsilon-greedy rollouts of the best checkpoint of an online DQN run."""
    return _rollout("expert", env, steps, seed, recorder, on_episode, opts)


@takes(LevelOptions)
def collect_medium(env: gym.Env, steps: int, seed: int, recorder: EpisodeRecorder,
                   on_episode: Callable[[float], None], opts: LevelOptions) -> dict:
    """Rollouts of the first checkpoint that scored about half the expert's normalized score."""
    return _rollout("medium", env, steps, seed, recorder, on_episode, opts)
