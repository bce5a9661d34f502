"""Fitted Q Evaluation (FQE), discrete actions (Le, Voloshin & Yue 2019, "Batch Policy
Learning under Constraints", section 4; d3rlpy's DiscreteFQE).

FQE fits Q^pi of a fixed policy pi by iterated regression on the dataset:

    Q_{k+1} = argmin_Q  E_data (Q(s, a) - r - gamma (1 - d) Q_k(s', pi(s')))^2

with Q_k a target network (hard copies every ``target_every`` updates: each copy is one
iteration of the Bellman evaluation operator), and estimates the policy's value as the
mean over the dataset's initial states of Q(s0, pi(s0)). pi(s') is computed once for the
whole dataset (the policy is fixed), so an update costs one forward-backward of Q.

Its settings are its own recorded protocol (:class:`FQEConfig`, validated like agent
configs), and its seed fixes the network's initial weights and the minibatches, so an
estimate is reproducible. FQE is only as good as the data's coverage of the pairs the
policy visits: where pi leaves the data, Q(s, pi(s)) is extrapolated, never regressed.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from offbench.agents.base import Transitions, pick
from offbench.agents.config import (
    MAX_BATCH,
    MAX_LAYERS,
    MAX_SEED,
    MAX_WIDTH,
    check_device,
    option,
    validate,
)
from offbench.agents.nets import adam, frozen_copy, hard_update, mlp
from offbench.ope.base import (
    EstimateResult,
    flat_obs,
    initial_observations,
    normalized,
    policy_actions,
)


@dataclass
class FQEConfig:
    """FQE's own protocol; recorded with every estimate."""

    updates: int = option(10_000, "gradient updates in all (100 target copies by default)",
                          lo=1)
    lr: float = option(1e-3, "Adam learning rate", lo=0.0, lo_open=True)
    hidden: tuple[int, ...] = option((256, 256), "MLP hidden widths", lo=1, hi=MAX_WIDTH,
                                     max_len=MAX_LAYERS)
    batch_size: int = option(256, "transitions per update", lo=1, hi=MAX_BATCH)
    gamma: float = option(0.99, "discount of the value estimated", lo=0.0, hi=1.0,
                          hi_open=True)
    target_every: int = option(100, "updates between target copies (one Bellman iteration)",
                               lo=1)
    seed: int = option(0, "seed of the initial weights and the minibatches", lo=0,
                       hi=MAX_SEED)
    device: str = option("cpu", "torch device", check=check_device)
    threads: int = option(1, "torch CPU threads (more collapse on a busy shared core)",
                          lo=1, hi=1024)

    def __post_init__(self) -> None:
        validate(self)


def fit_fqe(policy: Any, dataset: Any, config: FQEConfig
            ) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Q^pi of ``policy`` fitted on the whole dataset; (net, fit details)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        return _fit(policy, dataset, config)
    finally:
        torch.set_num_threads(threads)


def _fit(policy: Any, dataset: Any, config: FQEConfig) -> tuple[torch.nn.Module, dict[str, Any]]:
    data = Transitions.from_dataset(dataset, config.device)
    next_pi = torch.as_tensor(policy_actions(policy, data.next_obs.cpu().numpy()),
                              device=config.device)
    with torch.random.fork_rng(devices=[]):  # building draws weights: keep the caller's RNG
        torch.manual_seed(config.seed)
        q = mlp(data.obs.shape[1], int(dataset.num_actions), config.hidden).to(config.device)
    target, opt = frozen_copy(q), adam(q.parameters(), config.lr)
    gen = torch.Generator(device=config.device).manual_seed(config.seed)
    start, losses = time.perf_counter(), []
    for step in range(1, config.updates + 1):
        idx = torch.randint(len(data), (config.batch_size,), generator=gen, device=config.device)
        obs, act = data.obs.index_select(0, idx), data.actions.index_select(0, idx)
        with torch.no_grad():
            backup = pick(target(data.next_obs.index_select(0, idx)), next_pi.index_select(0, idx))
            y = (data.rewards.index_select(0, idx)
                 + config.gamma * (1 - data.terminated.index_select(0, idx)) * backup)
        loss = (pick(q(obs), act) - y).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % config.target_every == 0:
            hard_update(list(target.parameters()), list(q.parameters()))
        if step % max(1, config.updates // 20) == 0:
            losses.append(round(float(loss.detach()), 6))
    return q, {"seconds": round(time.perf_counter() - start, 3), "loss_curve": losses,
               "transitions": len(data)}


class FQE:
    name = "fqe"
    needs_q = False
    estimates_value = True
    higher_is_better = True

    def __init__(self, config: FQEConfig | None = None) -> None:
        self.config = config or FQEConfig()

    def estimate(self, policy: Any, dataset: Any, heldout: np.ndarray | None = None,
                 initial: np.ndarray | None = None) -> EstimateResult:
        """Fitted on the whole dataset (FQE needs every transition it can get; ``heldout``
        is for the scores that judge a learned Q, not for this one)."""
        q, fit = fit_fqe(policy, dataset, self.config)
        obs = flat_obs(initial_observations(dataset, initial))
        with torch.no_grad():
            q0 = q(torch.as_tensor(obs, device=self.config.device)).cpu().numpy()
        value = float(q0[np.arange(len(obs)), policy_actions(policy, obs)].mean())
        return EstimateResult(self.name, value, normalized=normalized(dataset, value),
                              details={"config": dataclasses.asdict(self.config),
                                       "initial_states": int(len(obs)), **fit})
