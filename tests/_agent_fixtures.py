"""Datasets and a toy external agent shared by the agent, loss, train and eval-CLI tests."""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from offbench.collect.recorder import EpisodeRecorder
from offbench.data import store

CARTPOLE = "CartPole-v1"

# The train loop does this itself; tests that drive agents directly must too, or two
# threads on a busy 2-core machine run many times slower than one.
torch.set_num_threads(1)


def heuristic_action(obs: np.ndarray) -> int:
    """Push towards the side the pole falls to: about 480 of CartPole's 500 points."""
    return int(obs[2] + obs[3] > 0)


def cartpole_arrays(steps: int = 8000, seed: int = 0, eps: tuple[float, ...] = (0.2, 0.5, 0.8)):
    """Epsilon-greedy heuristic data; epsilon cycles per episode, so quality is mixed."""
    env = gym.make(CARTPOLE)
    rng = np.random.default_rng(seed)
    rec = EpisodeRecorder()
    obs, _ = env.reset(seed=seed)
    rec.reset(obs)
    episode = 0
    for _ in range(steps):
        e = eps[episode % len(eps)]
        a = heuristic_action(obs) if rng.random() > e else int(rng.integers(2))
        obs, r, term, trunc, _ = env.step(a)
        rec.step(a, r, obs, term, trunc)
        if term or trunc:
            episode += 1
            obs, _ = env.reset()
            rec.reset(obs)
    env.close()
    return rec.arrays(), env.observation_space, env.action_space


def cartpole_meta(refs: bool = True) -> dict:
    meta = {"env_id": CARTPOLE, "algorithm_name": "eps-heuristic"}
    if refs:
        # Fixed references keep the tests off the 100-episode random measurement.
        meta.update(ref_min_score=22.0, ref_max_score=500.0)
    return meta


def cartpole_dataset(steps: int = 8000, seed: int = 0, refs: bool = True):
    """An in-memory CartPole Dataset (no store involved)."""
    arrays, obs_space, act_space = cartpole_arrays(steps, seed)
    return store.dataset_from_arrays(
        "test/cartpole/heuristic-v0", arrays, obs_space, act_space, cartpole_meta(refs)
    )


def install_cartpole(dataset_id: str = "test/cartpole/heuristic-v0", steps: int = 3000,
                     refs: bool = True) -> str:
    """Write a small CartPole dataset into the (temporary) store; returns its id."""
    arrays, obs_space, act_space = cartpole_arrays(steps)
    store.write_dataset(dataset_id, arrays, observation_space=obs_space,
                        action_space=act_space, metadata=cartpole_meta(refs))
    return dataset_id


def tiny_batch_source(n: int = 64, obs_dim: int = 4, num_actions: int = 3, seed: int = 0):
    """Random transitions with many terminations: a TD problem that converges fast."""
    g = torch.Generator().manual_seed(seed)
    from offbench.agents.base import Transitions

    obs = torch.randn(n, obs_dim, generator=g)
    return Transitions(
        obs=obs,
        actions=obs[:, :num_actions].argmax(1),  # a function of s, so BC can fit it too
        rewards=obs[:, 0].sign(),
        next_obs=torch.randn(n, obs_dim, generator=g),
        terminated=(torch.rand(n, generator=g) < 0.7).float(),
    )


def onehot_partial(num_states: int = 24, num_actions: int = 4, coverage: float = 0.5, seed: int = 0):
    """One-hot states; a fixed random half of the (s, a) pairs appear in the data."""
    rng = np.random.default_rng(seed)
    pairs = [(s, a) for s in range(num_states) for a in range(num_actions)]
    mask = np.zeros((num_states, num_actions), dtype=bool)
    for i in rng.permutation(len(pairs))[: int(coverage * len(pairs))]:
        mask[pairs[i]] = True
    for s in range(num_states):  # every state seen with at least one action
        if not mask[s].any():
            mask[s, rng.integers(num_actions)] = True
    s_idx, a_idx = np.nonzero(mask)
    from offbench.agents.base import Transitions

    obs = torch.eye(num_states)[torch.as_tensor(s_idx)]
    data = Transitions(
        obs=obs, actions=torch.as_tensor(a_idx), rewards=torch.zeros(len(s_idx)),
        next_obs=obs.clone(), terminated=torch.zeros(len(s_idx)),
    )
    return data, mask


@dataclass
class ToyConfig:
    """A method outside offbench: it declares its own config, no inheritance needed."""

    seed: int = field(default=0, metadata={"help": "seed"})
    batch_size: int = field(default=32, metadata={"help": "transitions per update"})
    gamma: float = field(default=0.9, metadata={"help": "discount"})
    lr: float = field(default=0.05, metadata={"help": "SGD step size"})
    num_updates: int = field(default=200, metadata={"help": "updates"})
    eval_every: int = field(default=100, metadata={"help": "evaluate every"})
    eval_episodes: int = field(default=2, metadata={"help": "episodes per evaluation"})
    log_every: int = field(default=50, metadata={"help": "log interval"})
    device: str = field(default="cpu", metadata={"help": "device"})
    threads: int = field(default=1, metadata={"help": "torch threads"})


class ToyAgent:
    """Linear Q with a one-step DQN target and plain SGD, written against the Protocol only."""

    Config = ToyConfig

    def __init__(self, config: ToyConfig, obs_dim: int, num_actions: int) -> None:
        self.config = config
        self.q = nn.Linear(obs_dim, num_actions)
        self.opt = torch.optim.SGD(self.q.parameters(), lr=config.lr)

    def update(self, batch) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            y = batch.rewards + self.config.gamma * (1 - batch.terminated) * self.q(
                batch.next_obs).amax(1)
        q = self.q(batch.obs).gather(1, batch.actions[:, None]).squeeze(1)
        loss = ((q - y) ** 2).mean()
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        return {"loss": loss.detach()}

    @torch.no_grad()
    def q_values(self, obs) -> torch.Tensor:
        return self.q(torch.as_tensor(obs, dtype=torch.float32))

    def act(self, obs) -> torch.Tensor:
        return self.q_values(obs).argmax(1)

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict(), "opt": self.opt.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.q.load_state_dict(state["q"])
        self.opt.load_state_dict(state["opt"])


class NanQAgent(ToyAgent):
    """Trains like ToyAgent (its loss stays finite), but its Q-values are NaN."""

    @torch.no_grad()
    def q_values(self, obs) -> torch.Tensor:
        return super().q_values(obs) * float("nan")


class WildActionAgent(ToyAgent):
    """Acts with the action one past the last: outside every Discrete action space."""

    def act(self, obs) -> torch.Tensor:
        return torch.full((len(obs),), self.q.out_features, dtype=torch.int64)
