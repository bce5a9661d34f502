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

The learner is the offline DQL agent (:mod:`offbench.agents.dql`: its Q network, target
network and TD update) and the RND networks are :mod:`offbench.agents.rnd`'s, fed online as
d3rlpy's ``fit_online`` feeds its offline algorithms. Only what online training adds lives
here: the replay buffer, the epsilon schedule, the intrinsic reward, and the env-step
schedule of updates and target copies.

The bonus is computed when a batch is replayed, with the current predictor, so a state stops
being rewarding as soon as the predictor has learned it. ``terminated`` alone ends the
bootstrap: a time-limit truncation is not the end of the MDP.

``encoder=conv`` gives the Q network the agents' conv encoder (MinAtar's reference: one 3x3
conv of 16 channels before the head; ``layers=1`` makes the head one hidden layer, as in
MinAtar's DQN). The RND pair stays an MLP on the flattened, normalized observation.

A run can stop after any env step and go on later: :meth:`OnlineDQN.checkpoint` holds
everything the loop carries (networks, optimizers, replay buffer, running statistics, the
Generator's and torch's RNG states, the step count, the current observation and return),
and the caller pickles the env with it, so a resumed run takes the same steps, bit for bit,
as one that never stopped.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from offbench.agents.base import Batch
from offbench.agents.dql import DQL
from offbench.agents.nets import hard_update
from offbench.agents.rnd import RND
from offbench.collect.options import PolicyOptions, require_range
from offbench.errors import InvalidInputError

# Sizes past these are typos, not experiments: refused before anything is allocated.
MAX_WIDTH = 4096
MAX_BATCH = 65_536
MAX_BUFFER = 100_000_000
# DQNConfig's fields newer than the standard datasets, with their defaults (see recorded()).
LATER_FIELDS = {"encoder": "mlp", "layers": 2}


@dataclass
class DQNConfig(PolicyOptions):
    """Online DQN + RND hyperparameters (one vocabulary with the offline agents).

    ``train_freq`` and ``target_update`` count env steps, as in rl-baselines3-zoo, whose
    tuned values these are. Every field is recorded in the dataset's recipe.
    """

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
    encoder: str = "mlp"
    layers: int = 2

    def __post_init__(self) -> None:
        if self.encoder not in ("mlp", "conv"):
            raise InvalidInputError(f"encoder must be mlp or conv, got {self.encoder!r}")
        require_range("layers", self.layers, 1, 8)
        for name in ("lr", "rnd_lr", "max_grad_norm", "obs_clip"):
            require_range(name, getattr(self, name), 0.0, 1e6, open_low=True)
        for name in ("gamma", "eps_start", "eps_end", "eps_fraction"):
            require_range(name, getattr(self, name), 0.0, 1.0)
        require_range("rnd_weight", self.rnd_weight, 0.0, 1e6)
        for name, high in (("hidden", MAX_WIDTH), ("rnd_hidden", MAX_WIDTH),
                           ("rnd_out", MAX_WIDTH), ("batch_size", MAX_BATCH),
                           ("buffer_size", MAX_BUFFER), ("train_freq", 1e9),
                           ("gradient_steps", 1000), ("target_update", 1e12)):
            require_range(name, getattr(self, name), 1, high)
        require_range("learning_starts", self.learning_starts, 0, 1e12)

    @classmethod
    def for_env(cls, env_id: str | None, given: dict[str, Any], rnd_weight: float = 0.0
                ) -> DQNConfig:
        """Defaults, then the env's tuned values and ``rnd_weight``, then the user's values."""
        return cls(**{**ENV_DEFAULTS.get(env_id or "", {}), "rnd_weight": rnd_weight, **given})

    @classmethod
    def resolve(cls, env_id: str, given: dict[str, Any]) -> DQNConfig:
        """The ``dqlrnd`` explorer's options: the bonus is on by default."""
        return cls.for_env(env_id, given, RND_WEIGHTS.get(env_id, 0.1))

    def recorded(self) -> dict[str, Any]:
        """The fields as a dataset's recipe records them. Those added after the standard
        datasets were collected (``LATER_FIELDS``) appear only where they differ from their
        default, so every earlier recipe still rebuilds to the same file bytes."""
        return {k: v for k, v in asdict(self).items()
                if k not in LATER_FIELDS or v != LATER_FIELDS[k]}

    def replay_bytes(self, obs_bytes: int, steps: int) -> int:
        """Memory the replay buffer can fill in ``steps`` env steps."""
        return min(self.buffer_size, steps) * (2 * obs_bytes + 16)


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
    # zoo: lr 6.3e-4, batch 128, buffer 50k, target every 250 steps, net 256x256,
    # exploration 0.12 -> 0.1; one gradient step per 2 env steps (zoo: one per step) to fit
    # a collection into minutes on one core.
    "LunarLander-v3": dict(lr=6.3e-4, hidden=256, batch_size=128, buffer_size=50_000,
                           learning_starts=1_000, train_freq=2, target_update=250,
                           eps_fraction=0.12, eps_end=0.1),
}
# MinAtar (Young & Tian 2019's DQN: one 3x3x16 conv and one 128-unit layer, batch 32,
# buffer 100k, 5000 steps before learning, a target copy every 1000 steps, epsilon 1 -> 0.1)
# with Adam at 1e-4 instead of their RMSProp, and one update per 4 env steps (theirs: per
# step, as Atari's DQN) so that a 2M-step expert run fits in well under an hour on one core.
# eps_fraction 0.05 of the 2M budget is their 100k-step schedule.
_MINATAR = dict(encoder="conv", layers=1, lr=1e-4, hidden=128, batch_size=32,
                buffer_size=100_000, learning_starts=5_000, train_freq=4, target_update=1_000,
                eps_fraction=0.05, eps_end=0.1)
for _game in ("Asterix", "Breakout", "Freeway", "Seaquest", "SpaceInvaders"):
    ENV_DEFAULTS[f"offbench/MinAtar-{_game}-v0"] = _MINATAR
# The explorer's RND weight per env when the caller gives none: the bonus is scaled to unit
# std, so it is comparable to one step of env reward.
RND_WEIGHTS = {"CartPole-v1": 0.1, "MountainCar-v0": 1.0, "Acrobot-v1": 0.1,
               "LunarLander-v3": 0.1}

# The agent never copies its target on its own (the copy follows env steps, below).
_NO_OWN_COPY = 2**62


def dql_agent(cfg: DQNConfig, obs_dim: int, num_actions: int,
              obs_shape: tuple[int, ...] | None = None) -> DQL:
    """The offline DQL agent with the online learner's settings.

    Its optimizer is torch's default (for-loop) Adam with the gradient clipped to
    ``max_grad_norm`` before each step: the standard datasets were collected with exactly
    this, and the fused Adam of :func:`offbench.agents.nets.adam` rounds differently in
    the last bit, which would change every collected transition after the first update.
    """
    config = DQL.Config(gamma=cfg.gamma, lr=cfg.lr, hidden=(cfg.hidden,) * cfg.layers,
                        huber=True, target_update="hard", target_every=_NO_OWN_COPY,
                        encoder=cfg.encoder)
    # the conv encoder turns the flat rows back into images of the env's shape
    shape = {"obs_shape": obs_shape} if cfg.encoder == "conv" else {}
    agent = DQL(config, obs_dim, num_actions, **shape)
    agent.q_opt = clipped_adam(agent.q.parameters(), cfg.lr, cfg.max_grad_norm)
    return agent


def clipped_adam(params, lr: float, max_norm: float | None = None) -> torch.optim.Adam:
    """torch's Adam; with ``max_norm``, the gradient's norm is clipped just before each step."""
    params = list(params)
    opt = torch.optim.Adam(params, lr=lr)
    if max_norm is not None:
        def clip(*_: Any) -> None:
            nn.utils.clip_grad_norm_(params, max_norm)

        opt.register_step_pre_hook(clip)
    return opt


def greedy(agent: DQL, obs: np.ndarray) -> int:
    """argmax_a Q(s, a) for one observation."""
    return int(agent.act(np.asarray(obs, np.float32).reshape(1, -1))[0])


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


class NoveltyBonus:
    """The explorer's intrinsic reward b: an RND pair (agents.rnd) on normalized observations.

    The normalization (running statistics, clipped) and the bonus's scale (the squared
    error's mean over the output, divided by its running std) are the online explorer's
    own; the offline distance :meth:`RND.forward` is a norm on a fixed normalizer.
    """

    def __init__(self, obs_dim: int, hidden: int = 64, out: int = 32, lr: float = 1e-3,
                 clip: float = 5.0) -> None:
        self.rnd = RND(obs_dim, (hidden, hidden), out)
        self.opt = clipped_adam(self.rnd.predictor.parameters(), lr)
        self.obs_rms = RunningMeanStd((obs_dim,))
        self.bonus_rms = RunningMeanStd()
        self.clip = clip

    def _normalize(self, obs: torch.Tensor) -> torch.Tensor:
        mean = torch.as_tensor(self.obs_rms.mean, dtype=torch.float32)
        std = torch.as_tensor(self.obs_rms.std, dtype=torch.float32)
        return ((obs - mean) / std).clamp(-self.clip, self.clip)

    def _raw(self, obs: torch.Tensor) -> torch.Tensor:
        z = self._normalize(obs)
        return (self.rnd.predictor(z) - self.rnd.target(z)).pow(2).mean(1)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray | torch.Tensor) -> np.ndarray:
        """The scaled bonus b for a batch of raw observations, without training."""
        err = self._raw(torch.as_tensor(np.asarray(obs), dtype=torch.float32))
        return (err / float(self.bonus_rms.std)).numpy()

    def train_step(self, obs: torch.Tensor) -> torch.Tensor:
        """Fit the predictor on ``obs`` and return their scaled bonus (detached)."""
        err = self._raw(obs)
        self.opt.zero_grad(set_to_none=True)
        err.mean().backward()
        self.opt.step()
        raw = err.detach()
        self.bonus_rms.update(raw.numpy())
        return raw / float(self.bonus_rms.std)


class Replay:
    """Preallocated ring buffer of transitions (numpy, sampled with the run's Generator).

    Observations are kept in the env's dtype (uint8 images: a quarter of float32's memory,
    and of a checkpoint's size) and become float32 when sampled, which is exact for them.
    """

    def __init__(self, size: int, obs_shape: tuple[int, ...], dtype=np.float32) -> None:
        self.obs = np.zeros((size, *obs_shape), dtype)
        self.next_obs = np.zeros((size, *obs_shape), dtype)
        self.actions = np.zeros(size, np.int64)
        self.rewards = np.zeros(size, np.float32)
        self.terms = np.zeros(size, np.float32)
        self.size, self.pos, self.full = size, 0, False

    def add(self, obs, action, reward, next_obs, terminated) -> None:
        """One transition; an image observation (7x7x3) is stored flat, as agents see it."""
        i = self.pos
        self.obs[i], self.actions[i], self.rewards[i] = np.reshape(obs, -1), action, reward
        self.next_obs[i], self.terms[i] = np.reshape(next_obs, -1), terminated
        self.pos = (i + 1) % self.size
        self.full = self.full or self.pos == 0

    def sample(self, rng: np.random.Generator, n: int) -> Batch:
        idx = rng.integers(0, self.size if self.full else self.pos, size=n)
        obs, next_obs = (np.asarray(a[idx], np.float32) for a in (self.obs, self.next_obs))
        return Batch(*(torch.from_numpy(a) for a in
                       (obs, self.actions[idx], self.rewards[idx], next_obs, self.terms[idx])))

    _ARRAYS = ("obs", "next_obs", "actions", "rewards", "terms")

    def state(self) -> dict[str, Any]:
        """The filled part of the buffer and its position (a checkpoint's)."""
        n = self.size if self.full else self.pos
        return {**{k: getattr(self, k)[:n].copy() for k in self._ARRAYS},
                "pos": self.pos, "full": self.full}

    def load(self, state: dict[str, Any]) -> None:
        for k in self._ARRAYS:
            getattr(self, k)[:len(state[k])] = state[k]
        self.pos, self.full = int(state["pos"]), bool(state["full"])


class OnlineDQN:
    """The offline DQL agent trained online: ``run`` is the whole loop (resumable)."""

    def __init__(self, obs_dim: int, num_actions: int, cfg: DQNConfig, seed: int,
                 obs_shape: tuple[int, ...] | None = None, obs_dtype=np.float32) -> None:
        # One thread: on a shared 2-core machine a second thread makes small nets slower.
        torch.set_num_threads(1)
        torch.manual_seed(seed)  # the Q net's init, then the RND pair's
        self.cfg, self.num_actions = cfg, num_actions
        self.agent = dql_agent(cfg, obs_dim, num_actions, obs_shape)
        self.bonus = NoveltyBonus(obs_dim, cfg.rnd_hidden, cfg.rnd_out, cfg.rnd_lr,
                                  cfg.obs_clip)
        self.rng = np.random.default_rng(seed)
        self.replay = Replay(cfg.buffer_size, (obs_dim,), obs_dtype)
        # the loop's own state: env steps taken, the current observation and its return
        self.t, self.obs, self.ep_return = 0, None, 0.0

    @classmethod
    def for_env(cls, env: gym.Env, cfg: DQNConfig, seed: int) -> OnlineDQN:
        """A learner sized for ``env``'s observations (their image shape and dtype)."""
        space = env.observation_space
        return cls(int(np.prod(space.shape)), int(env.action_space.n), cfg, seed,
                   tuple(space.shape), np.dtype(space.dtype or np.float32))

    def checkpoint(self) -> dict[str, Any]:
        """Everything :meth:`run` carries from one step to the next (the env aside)."""
        bonus = self.bonus
        return {"agent": self.agent.state_dict(), "rnd": bonus.rnd.state_dict(),
                "rnd_opt": bonus.opt.state_dict(),
                "rms": [vars(bonus.obs_rms).copy(), vars(bonus.bonus_rms).copy()],
                "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state(),
                "replay": self.replay.state(), "t": self.t, "obs": self.obs,
                "ep_return": self.ep_return}

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`checkpoint`'s output."""
        self.agent.load_state_dict(state["agent"])
        self.bonus.rnd.load_state_dict(state["rnd"])
        self.bonus.opt.load_state_dict(state["rnd_opt"])
        saved = state["rms"]
        for rms, values in zip((self.bonus.obs_rms, self.bonus.bonus_rms), saved, strict=True):
            vars(rms).update(values)
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        self.replay.load(state["replay"])
        self.t, self.obs, self.ep_return = int(state["t"]), state["obs"], state["ep_return"]

    @property
    def updates(self) -> int:
        return self.agent.updates_done

    def epsilon(self, step: int, total: int) -> float:
        frac = min(1.0, step / max(1.0, self.cfg.eps_fraction * total))
        return self.cfg.eps_start + frac * (self.cfg.eps_end - self.cfg.eps_start)

    def act(self, obs: np.ndarray, eps: float) -> int:
        if self.rng.random() < eps:
            return int(self.rng.integers(self.num_actions))
        return greedy(self.agent, obs)

    def update(self) -> dict[str, Any]:
        """One DQL update on a replayed batch whose rewards carry the bonus."""
        batch = self.replay.sample(self.rng, self.cfg.batch_size)
        if self.cfg.rnd_weight > 0:
            bonus = self.bonus.train_step(batch.next_obs)
            batch = batch._replace(rewards=batch.rewards + self.cfg.rnd_weight * bonus)
        return self.agent.update(batch)

    def run(
        self,
        env: gym.Env,
        steps: int,
        seed: int,
        on_transition: Callable[..., None] | None = None,
        on_reset: Callable[[np.ndarray], None] | None = None,
        on_episode: Callable[[float], None] | None = None,
        on_step: Callable[[int], bool] | None = None,
        stop_at: int | None = None,
    ) -> bool:
        """Train online up to env step ``steps`` (or ``stop_at``, to go on later with the
        same env); True once the run is over (all its steps, or ``on_step`` stopped it).

        ``on_reset(obs)`` / ``on_transition(a, r, s', term, trunc)`` see every step the explorer
        takes (the recorder plugs in here); ``on_step(t)`` runs after each step and may return
        True to stop early (evaluation hooks use it).
        """
        if self.t == 0:
            self.obs, _ = env.reset(seed=seed)
            env.action_space.seed(seed)
            if on_reset:
                on_reset(self.obs)
        end = steps if stop_at is None else min(steps, stop_at)
        while self.t < end:
            self._step(env, steps, on_transition, on_reset, on_episode)
            self._learn(self.t)
            if on_step and on_step(self.t):
                return True
        return self.t >= steps

    def _step(self, env: gym.Env, steps: int, on_transition, on_reset, on_episode) -> None:
        """One env step of the epsilon-greedy explorer, into the replay buffer."""
        obs, t = self.obs, self.t
        action = self.act(obs, self.epsilon(t, steps))
        next_obs, reward, term, trunc, _ = env.step(action)
        if on_transition:
            on_transition(action, reward, next_obs, term, trunc)
        self.replay.add(obs, action, reward, next_obs, float(term))
        if self.cfg.rnd_weight > 0:
            self.bonus.obs_rms.update(next_obs)
        self.ep_return += float(reward)
        self.obs, self.t = next_obs, t + 1
        if term or trunc:
            if on_episode:
                on_episode(self.ep_return)
            self.ep_return = 0.0
            self.obs, _ = env.reset()
            if on_reset and t + 1 < steps:
                on_reset(self.obs)

    def _learn(self, done: int) -> None:
        """The env-step schedule: updates every ``train_freq`` steps once ``learning_starts``
        have been taken, and a copy into Q_hat every ``target_update`` steps."""
        cfg = self.cfg
        if done >= cfg.learning_starts and done % cfg.train_freq == 0:
            for _ in range(cfg.gradient_steps):
                self.update()
        if done % cfg.target_update == 0:
            hard_update(self.agent.q_target, self.agent.q)
