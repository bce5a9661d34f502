"""The estimator interface: what every offline policy evaluation (OPE) method implements.

An estimator answers "how good is this policy?" from a dataset alone, without running
the policy in the environment. ``estimate(policy, dataset, heldout=...)`` returns an
:class:`EstimateResult`: one number (``value``) and whatever the method wants recorded
(``details``). Two kinds of number exist, and the attributes say which:

- ``estimates_value``: ``value`` is an estimate of the policy's discounted return from the
  dataset's initial states (FQE, the agent's own initial-state Q); it can be compared with
  the exact V^pi and put on the dataset's normalized scale;
- otherwise ``value`` is a selection score only (TD error, action agreement), used to
  rank policies; ``higher_is_better`` says which way.

A policy is anything with ``act(obs) -> actions`` (an agent); an estimator with
``needs_q`` also calls ``policy.q_values(obs) -> (N, A)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from offbench.errors import InvalidInputError


@dataclass
class EstimateResult:
    """One estimator's answer for one policy."""

    estimator: str
    value: float
    normalized: float | None = None  # value on the dataset's 0-100 scale (value estimates)
    details: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"estimator": self.estimator, "value": self.value,
                "normalized": self.normalized, "details": self.details}


@runtime_checkable
class Estimator(Protocol):
    """One OPE method. ``heldout``: transition indices the method may score on (the
    validation split); None means the whole dataset."""

    name: str
    needs_q: bool
    estimates_value: bool
    higher_is_better: bool

    def estimate(self, policy: Any, dataset: Any, heldout: np.ndarray | None = None
                 ) -> EstimateResult:
        """A value estimator (``estimates_value``) also takes ``initial=``: the observations
        to value the policy from, instead of the dataset's episode starts."""
        ...


def flat_obs(obs: np.ndarray) -> np.ndarray:
    """Observations as (N, obs_dim) float32 rows, as agents are fed them."""
    obs = np.asarray(obs)
    return obs.reshape(obs.shape[0], -1).astype(np.float32)


def policy_actions(policy: Any, obs: np.ndarray, chunk: int = 65_536) -> np.ndarray:
    """The policy's actions on a batch of observations, as int64 (chunked: a big dataset
    must not build one huge activation)."""
    obs = flat_obs(obs)
    parts = [_numpy(policy.act(obs[i:i + chunk])) for i in range(0, len(obs), chunk)]
    return np.concatenate(parts).astype(np.int64).reshape(len(obs)) if parts else \
        np.zeros(0, dtype=np.int64)


def policy_q(policy: Any, obs: np.ndarray, chunk: int = 65_536) -> np.ndarray:
    """The policy's own Q(s, .) on a batch, float64 (N, A)."""
    if not callable(getattr(policy, "q_values", None)):
        raise InvalidInputError(f"{type(policy).__name__} has no q_values: this estimator "
                                "needs an agent with Q-values (not BC)")
    obs = flat_obs(obs)
    parts = [_numpy(policy.q_values(obs[i:i + chunk])) for i in range(0, len(obs), chunk)]
    return np.concatenate(parts).astype(np.float64).reshape(len(obs), -1)


def initial_observations(dataset: Any, initial: np.ndarray | None = None) -> np.ndarray:
    """``initial``, else the first observation of every episode: the start-state
    distribution the data shows (when its episodes are trajectories from the env's reset;
    a grid world's one-step samples are not, so its start state is passed instead)."""
    if initial is not None:
        return np.asarray(initial)
    return np.asarray(dataset.observations)[np.asarray(dataset.episode_starts)]


def _numpy(x: Any) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def rows(dataset: Any, heldout: np.ndarray | None) -> np.ndarray:
    """The transition indices an estimator scores on: ``heldout``, or all of them."""
    if heldout is None:
        return np.arange(len(dataset))
    idx = np.asarray(heldout, dtype=np.int64)
    if idx.size == 0:
        raise InvalidInputError("the held-out split is empty: raise the split fraction")
    return idx


def normalized(dataset: Any, value: float) -> float | None:
    """``value`` on the dataset's 0-100 reference scale. The references are undiscounted
    returns and ``value`` a discounted one, so this is exact only as gamma -> 1 (or for
    short episodes); rankings (Spearman's rho, regret@1) do not depend on it."""
    out = dataset.normalize_score(value) if hasattr(dataset, "normalize_score") else None
    return None if out is None else float(out)
