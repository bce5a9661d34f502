"""The Python API: the CLI's train-evaluate-load loop as three functions.

    offbench.fit(algo, dataset=..., seeds=..., steps=..., out=..., **options)
        what ``offbench eval`` does: one run folder per seed; returns a :class:`FitResult`
    offbench.load_agent(run_dir)
        the agent a run folder's config and checkpoint describe, ready to ``act``
    offbench.evaluate(agent_or_run_dir, episodes=..., dataset=...)
        greedy returns on the dataset's environment, with the run's evaluation seeds

Why ``fit`` and not ``train``: ``offbench.train`` is the subpackage holding the loop and
the run folders, and Python sets a package's attribute to its subpackage whenever that
subpackage is first imported, so a function of the same name would be silently replaced
by the module mid-session. ``fit`` is d3rlpy's name for the same call.

This module imports torch (through :mod:`offbench.runs`); ``offbench/__init__`` loads it
on first use of one of these names, so ``import offbench`` stays fast.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from offbench import runs
from offbench.data import load_dataset
from offbench.envs.evaluate import env_id_of, env_kwargs_of, eval_seed, make_eval_env
from offbench.envs.evaluate import evaluate as rollout
from offbench.errors import InvalidInputError
from offbench.train import DEFAULT_DATASET, DEFAULT_RUNS, TrainRequest, parse_seeds, run_seeds


@dataclasses.dataclass(frozen=True)
class FitResult:
    """What :func:`fit` trained: each seed's summary fields plus its ``run_dir``."""

    algo: str
    dataset: str
    summaries: list[dict[str, Any]]

    @property
    def run_dirs(self) -> list[Path]:
        """One run folder per seed, in the order of ``seeds``."""
        return [Path(s["run_dir"]) for s in self.summaries]

    @property
    def final_returns(self) -> list[float]:
        """Each seed's mean return at the last evaluation."""
        return [s["final_return"] for s in self.summaries]

    @property
    def mean_final_normalized(self) -> float | None:
        """The mean D4RL-normalized final score over seeds (None without reference scores)."""
        norms = [s["final_normalized"] for s in self.summaries]
        return None if None in norms else sum(norms) / len(norms)


def _seed_list(seeds: int | str | Iterable[int]) -> list[int]:
    if isinstance(seeds, str):
        return parse_seeds(seeds)
    items = [seeds] if isinstance(seeds, int) else list(seeds)
    if not items or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in items):
        raise InvalidInputError(
            f"seeds={seeds!r}: pass a non-negative int, a list of them, or a range like '0-4'")
    return list(dict.fromkeys(items))


def fit(algo: str, dataset: Any = DEFAULT_DATASET, seeds: int | str | Iterable[int] = (0, 1, 2, 3, 4),
        steps: int | None = None, out: str | Path = DEFAULT_RUNS, *,
        eval_every: int | None = None, eval_episodes: int | None = None,
        precision: str | None = None, resume: bool = False, overwrite: bool = False,
        workers: int | None = None, stack_seeds: bool | None = None, quiet: bool = False,
        logger: str | type | Iterable[str | type] | None = None, **options: Any
        ) -> FitResult:
    """Train ``algo`` offline on ``dataset`` (an id, or a loaded Dataset), one run per seed.

    The keywords are ``offbench eval``'s flags (``steps`` is ``--steps``); ``options`` are
    its ``--set`` agent options (``hidden=(64, 64)``, ``lr=1e-3``, ``log_every=50``), as
    Python values or strings. Runs are written under ``out`` exactly as the CLI writes
    them, and every mistake is the CLI's one-line :class:`offbench.errors.OffbenchError`.
    ``logger``: ``--logger``, e.g. ``"tensorboard"`` or a list; a registered name or a
    logger class (:mod:`offbench.train.loggers`), besides the always-written JSONL.
    """
    dataset_id = getattr(dataset, "id", dataset)
    overrides = dict(options)
    for key, value in (("num_updates", steps), ("eval_every", eval_every),
                       ("eval_episodes", eval_episodes), ("precision", precision)):
        if value is not None:
            overrides[key] = value
    summaries = run_seeds(TrainRequest.build(
        algo, dataset_id, _seed_list(seeds), out, overrides, resume=resume,
        overwrite=overwrite, quiet=quiet, workers=workers, stack_seeds=stack_seeds,
        logger=logger))
    return FitResult(algo, str(dataset_id), summaries)


def load_agent(run_dir: str | Path, device: str = "cpu"):
    """The agent of a run folder, with the weights of its last checkpoint, ready to ``act``.

    Built from the run's config (algorithm and agent config) and its checkpoint (read
    as tensors only, so a checkpoint cannot run code); ``device`` replaces the device it
    trained on. A plugin's algorithm must be installed, as it was for training. The one
    loader: :func:`offbench.runs.load_agent`.
    """
    return runs.load_agent(run_dir, device)


def _normalized(mean: float, lo: float | None, hi: float | None) -> float | None:
    """D4RL's 100 (R - R_min) / (R_max - R_min), as ``Dataset.normalize_score``."""
    if lo is None or hi is None or hi == lo:
        return None
    return 100.0 * (mean - lo) / (hi - lo)


def _where(agent_or_run_dir: Any, dataset: Any) -> tuple[Any, tuple, tuple, int]:
    """(agent, (env id, env kwargs), (ref_min, ref_max), episodes): the dataset's env and
    references, else the run's; the run's episodes per evaluation (10 for an agent)."""
    agent, env, refs, episodes = agent_or_run_dir, None, (None, None), 10
    if isinstance(agent_or_run_dir, str | Path):
        record = runs.run_record(Path(agent_or_run_dir))
        data = record["dataset"]
        agent = load_agent(agent_or_run_dir)
        env = (data["env_id"], data.get("env_kwargs") or {})
        refs = (data.get("ref_min_score"), data.get("ref_max_score"))
        episodes = int((record.get("protocol") or {}).get("eval_episodes", episodes))
    if dataset is not None:
        if isinstance(dataset, str):
            dataset = load_dataset(dataset)
        env = (env_id_of(dataset), env_kwargs_of(dataset))
        refs = (dataset.ref_min_score, dataset.ref_max_score)
    if env is None:
        raise InvalidInputError(
            "evaluate(agent) needs dataset=ID to know the environment (a run folder knows "
            "its own)")
    return agent, env, refs, episodes


def evaluate(agent_or_run_dir: Any, episodes: int | None = None, dataset: Any = None,
             seed: int | None = None) -> dict[str, Any]:
    """Greedy returns of an agent (or of a run folder's agent) on its dataset's env.

    A run folder knows its environment and reference scores; an agent object needs
    ``dataset`` (an id or a loaded Dataset), which also overrides a run's. Episode i
    starts from env seed ``seed + i``. By default ``seed`` and ``episodes`` are those of
    the run's own evaluations (for an agent: its config's seed, and 10 episodes), so a
    run folder's final evaluation is reproduced. Returns ``returns``, ``mean_return``
    and ``normalized``, as a run's evaluations record them.
    """
    agent, (env_id, env_kwargs), refs, own_episodes = _where(agent_or_run_dir, dataset)
    episodes = own_episodes if episodes is None else episodes
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise InvalidInputError(f"episodes must be a positive integer, got {episodes!r}")
    if seed is None:
        seed = eval_seed(getattr(getattr(agent, "config", None), "seed", 0))
    envs = make_eval_env(env_id, episodes, **env_kwargs)
    try:
        returns = rollout(agent, envs, seed)
    finally:
        envs.close()
    mean = float(np.mean(returns))  # numpy's pairwise sum, as a run's evaluations
    return {"returns": returns, "mean_return": mean, "normalized": _normalized(mean, *refs)}


__all__ = ["FitResult", "evaluate", "fit", "load_agent"]
