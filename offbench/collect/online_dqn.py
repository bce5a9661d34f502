"""Online DQN with an optional Random Network Distillation bonus: the engine behind the
``dqlrnd`` explorer and the ``expert`` / ``medium`` policies.

DQN (Mnih et al., 2015, "Human-level control through deep reinforcement learning"):

    y = r_train + gamma * (1 - terminated) * max_a' Q_hat(s', a'),   loss = Huber(y - Q(s, a))

with a hard-updated target network Q_hat, a linear epsilon schedule and a replay buffer.
The training reward adds an RND bonus (Burda et al., 2019, "Exploration by Random Network
Distillation"):

    z = clip((s' - mu) / sigma, -5, 5)            (running mean / std of observations)
    b = ||f(z) - f'(z)||^2 / sigma_b               (f' fixed random net, f trained to match it,
    r_train = r + rnd_weight * b                    sigma_b a running std of the raw bonus)

The bonus is computed when a batch is replayed, with the current predictor, so a state stops
being rewarding as soon as the predictor has learned it. ``terminated`` alone ends the
bootstrap: a time-limit truncation is not the end of the MDP.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn


@dataclass
class DQNConfig:
    """Online DQN + RND hyperparameters (one vocabulary with the offline agents)."""

    lr: float = 1e-3
    gamma: float = 0.99
    hidden: int = 128
    batch_size: int = 64
    buffer_size: int = 100_000
    learning_starts: int = 1_000
    train_freq: int = 4
    gradient_steps: int = 1
    target_update: int = 500
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_fraction: float = 0.2
    max_grad_norm: float = 10.0
    rnd_weight: float = 0.0
    rnd_lr: float = 1e-3
    rnd_hidden: int = 64
    rnd_out: int = 32
    obs_clip: float = 5.0


# Starting points adapted from rl-baselines3-zoo's tuned DQN hyperparameters
# (hyperparams/dqn.yml), scaled to one gradient step per `train_freq` env steps.
ENV_DEFAULTS: dict[str, dict[str, Any]] = {
    "CartPole-v1": dict(lr=1e-3, hidden=128, batch_size=64, buffer_size=50_000,
                        learning_starts=1_000, train_freq=2, target_update=250,
                        eps_fraction=0.15, eps_end=0.04),
    "MountainCar-v0": dict(lr=1e-3, gamma=0.99, hidden=128, batch_size=128,
                           buffer_size=100_000, learning_starts=1_000, train_freq=2,
                           target_update=500, eps_fraction=0.2, eps_end=0.05),
    "Acrobot-v1": dict(lr=6.3e-4, hidden=128, batch_size=128, buffer_size=50_000,
                       learning_starts=1_000, train_freq=2, target_update=250,
                       eps_fraction=0.12, eps_end=0.05),
}


def make_config(env_id: str | None, overrides: dict[str, Any]) -> DQNConfig:
    """Defaults, then the env's tuned values, then the caller's overrides (types coerced)."""
    values = dict(ENV_DEFAULTS.get(env_id or "", {}))
    fields = {f.name: f for f in dataclasses.fields(DQNConfig)}
    for key, value in overrides.items():
        if key not in fields:
            continue
        values[key] = coerce(value, type(getattr(DQNConfig(), key)))
    return DQNConfig(**values)


def coerce(value: Any, kind: type) -> Any:
    """Convert a CLI string ('1e-3', '50000', 'true') to the type of a default."""
    if not isinstance(value, str):
        return kind(value)
    if kind is bool:
        return value.strip().lower() in ("1", "true", "yes", "on")
    if kind is int:
        return int(float(value))
    return kind(value)


def mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, out))


class RunningMeanStd:
    """Mean and variance of a stream, merged batch by batch (Chan et al.'s parallel update)."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64).reshape((-1,) + self.mean.shape)
        b_mean, b_var, b_count = x.mean(0), x.var(0), x.shape[0]
        delta, total = b_mean - self.mean, self.count + b_count
        self.mean = self.mean + delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta**2 * self.count * b_count / total
        self.var, self.count = m2 / total, total

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var) + 1e-8


class RND(nn.Module):
    """Observation-only RND novelty bonus: high on states the predictor has not been fit to."""

    def __init__(self, obs_dim: int, hidden: int = 64, out: int = 32, lr: float = 1e-3,
                 clip: float = 5.0) -> None:
        super().__init__()
        self.target = mlp(obs_dim, hidden, out)
        self.predictor = mlp(obs_dim, hidden, out)
        self.target.requires_grad_(False)
        self.opt = torch.optim.Adam(self.predictor.parameters(), lr=lr)
        self.obs_rms = RunningMeanStd((obs_dim,))
        self.bonus_rms = RunningMeanStd()
        self.clip = clip

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        mean = torch.as_tensor(self.obs_rms.mean, dtype=torch.float32)
        std = torch.as_tensor(self.obs_rms.std, dtype=torch.float32)
        return ((obs - mean) / std).clamp(-self.clip, self.clip)

    def raw_error(self, obs: torch.Tensor) -> torch.Tensor:
        z = self.normalize(obs)
        return (self.predictor(z) - self.target(z)).pow(2).mean(1)

    @torch.no_grad()
    def bonus(self, obs: np.ndarray | torch.Tensor) -> np.ndarray:
        """The scaled bonus b for a batch of raw observations, without training."""
        err = self.raw_error(torch.as_tensor(np.asarray(obs), dtype=torch.float32))
        return (err / float(self.bonus_rms.std)).numpy()

    def train_step(self, obs: torch.Tensor) -> torch.Tensor:
        """Fit the predictor on ``obs`` and return their scaled bonus (detached)."""
        err = self.raw_error(obs)
        self.opt.zero_grad(set_to_none=True)
        err.mean().backward()
        self.opt.step()
        raw = err.detach()
        self.bonus_rms.update(raw.numpy())
        return raw / float(self.bonus_rms.std)


class Replay:
    """Preallocated ring buffer of transitions (numpy, sampled with the run's Generator)."""

    def __init__(self, size: int, obs_shape: tuple[int, ...]) -> None:
        self.obs = np.zeros((size, *obs_shape), np.float32)
        self.next_obs = np.zeros((size, *obs_shape), np.float32)
        self.actions = np.zeros(size, np.int64)
        self.rewards = np.zeros(size, np.float32)
        self.terms = np.zeros(size, np.float32)
        self.size, self.pos, self.full = size, 0, False

    def add(self, obs, action, reward, next_obs, terminated) -> None:
        i = self.pos
        self.obs[i], self.actions[i], self.rewards[i] = obs, action, reward
        self.next_obs[i], self.terms[i] = next_obs, terminated
        self.pos = (i + 1) % self.size
        self.full = self.full or self.pos == 0

    def sample(self, rng: np.random.Generator, n: int) -> tuple[torch.Tensor, ...]:
        idx = rng.integers(0, self.size if self.full else self.pos, size=n)
        return tuple(torch.from_numpy(a[idx]) for a in
                     (self.obs, self.actions, self.rewards, self.next_obs, self.terms))


class OnlineDQN:
    """A DQN learner that drives an env step by step; ``run`` is the whole online loop."""

    def __init__(self, obs_dim: int, num_actions: int, cfg: DQNConfig, seed: int) -> None:
        # One thread: on a shared 2-core machine a second thread makes small nets slower.
        torch.set_num_threads(1)
        torch.manual_seed(seed)
        self.cfg, self.num_actions = cfg, num_actions
        self.q = mlp(obs_dim, cfg.hidden, num_actions)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.opt = torch.optim.Adam(self.q.parameters(), lr=cfg.lr)
        self.rnd = RND(obs_dim, cfg.rnd_hidden, cfg.rnd_out, cfg.rnd_lr, cfg.obs_clip)
        self.rng = np.random.default_rng(seed)
        self.replay = Replay(cfg.buffer_size, (obs_dim,))
        self.updates = 0

    def epsilon(self, step: int, total: int) -> float:
        frac = min(1.0, step / max(1.0, self.cfg.eps_fraction * total))
        return self.cfg.eps_start + frac * (self.cfg.eps_end - self.cfg.eps_start)

    @torch.no_grad()
    def greedy(self, obs: np.ndarray) -> np.ndarray:
        q = self.q(torch.as_tensor(np.asarray(obs, np.float32).reshape(-1, self.q[0].in_features)))
        return q.argmax(1).numpy()

    def act(self, obs: np.ndarray, eps: float) -> int:
        if self.rng.random() < eps:
            return int(self.rng.integers(self.num_actions))
        return int(self.greedy(obs)[0])

    def update(self) -> dict[str, float]:
        """One gradient step on a replayed batch (and one RND predictor step)."""
        cfg = self.cfg
        obs, act, rew, next_obs, term = self.replay.sample(self.rng, cfg.batch_size)
        if cfg.rnd_weight > 0:
            rew = rew + cfg.rnd_weight * self.rnd.train_step(next_obs)
        with torch.no_grad():
            y = rew + cfg.gamma * (1.0 - term) * self.q_target(next_obs).max(1).values
        q = self.q(obs).gather(1, act[:, None]).squeeze(1)
        loss = nn.functional.smooth_l1_loss(q, y)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.q.parameters(), cfg.max_grad_norm)
        self.opt.step()
        self.updates += 1
        return {"loss": loss.item()}

    def run(
        self,
        env: gym.Env,
        steps: int,
        seed: int,
        on_transition: Callable[..., None] | None = None,
        on_reset: Callable[[np.ndarray], None] | None = None,
        on_episode: Callable[[float], None] | None = None,
        on_step: Callable[[int], bool] | None = None,
    ) -> None:
        """Train online for ``steps`` env steps.

        ``on_reset(obs)`` / ``on_transition(a, r, s', term, trunc)`` see every step the explorer
        takes (the recorder plugs in here); ``on_step(t)`` runs after each step and may return
        True to stop early (evaluation hooks use it).
        """
        cfg = self.cfg
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        if on_reset:
            on_reset(obs)
        ep_return = 0.0
        for t in range(steps):
            action = self.act(obs, self.epsilon(t, steps))
            next_obs, reward, term, trunc, _ = env.step(action)
            if on_transition:
                on_transition(action, reward, next_obs, term, trunc)
            self.replay.add(obs, action, reward, next_obs, float(term))
            if cfg.rnd_weight > 0:
                self.rnd.obs_rms.update(next_obs)
            ep_return += float(reward)
            obs = next_obs
            if term or trunc:
                if on_episode:
                    on_episode(ep_return)
                ep_return = 0.0
                obs, _ = env.reset()
                if on_reset and t + 1 < steps:
                    on_reset(obs)
            if t + 1 >= cfg.learning_starts and (t + 1) % cfg.train_freq == 0:
                for _ in range(cfg.gradient_steps):
                    self.update()
            if (t + 1) % cfg.target_update == 0:
                self.q_target.load_state_dict(self.q.state_dict())
            if on_step and on_step(t + 1):
                break


def evaluate(
    policy: Callable[[np.ndarray], np.ndarray], env_spec, episodes: int, seed: int
) -> np.ndarray:
    """Returns of ``episodes`` greedy episodes run in lockstep on seeded copies of the env."""
    envs = [gym.make(env_spec) for _ in range(episodes)]
    obs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)]).astype(np.float32)
    returns = np.zeros(episodes)
    live = np.ones(episodes, dtype=bool)
    while live.any():
        idx = np.flatnonzero(live)
        actions = policy(obs[idx])
        for j, a in zip(idx, actions, strict=True):
            o, r, term, trunc, _ = envs[j].step(int(a))
            returns[j] += float(r)
            obs[j] = o
            live[j] = not (term or trunc)
    for e in envs:
        e.close()
    return returns
