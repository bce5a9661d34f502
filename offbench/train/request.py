"""One training request: what ``offbench eval`` (or ``fit``, a sweep cell, a report's
missing runs) asks ``run_seeds`` to train, every value already checked.

Each edge (the CLI, the Python API, a protocol file's cell, a report's plan) builds one
with :meth:`TrainRequest.build` from the user's ``--set``-style options; below the edges
nothing reads a dict of settings: the protocol is a :class:`RunProtocol` and the agent's
options are its built config.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offbench.train.loggers import resolve_loggers
from offbench.train.protocol import RunProtocol, check_seed_count, resolve_options


@dataclass(frozen=True)
class TrainRequest:
    """One run per seed of ``algo`` on ``dataset_id`` under ``runs_dir``.

    ``config``: the agent's config with every option checked (its bounds and
    ``validate``) and the protocol's fields copied in; ``loggers``: logger classes besides
    the always-on JSONL; ``workers`` / ``stack_seeds``: ``None`` lets the plan choose.
    """

    algo: str
    dataset_id: str
    seeds: tuple[int, ...]
    runs_dir: str | Path
    protocol: RunProtocol
    config: Any
    resume: bool = False
    overwrite: bool = False
    quiet: bool = False
    workers: int | None = None
    stack_seeds: bool | None = None
    loggers: tuple[type, ...] = ()

    @classmethod
    def build(cls, algo: str, dataset_id: str, seeds: Iterable[int],
              runs_dir: str | Path = "runs", options: dict[str, Any] | None = None, *,
              protocol: RunProtocol | None = None, resume: bool = False,
              overwrite: bool = False, quiet: bool = False, workers: int | None = None,
              stack_seeds: bool | None = None,
              logger: str | type | Iterable[str | type] | None = None) -> TrainRequest:
        """The request ``options`` ask for, refused here if anything is wrong.

        ``options`` are ``--set``-style: the agent's own options and, when no
        ``protocol`` is given, the protocol's keys (``num_updates``, ``precision``, ...).
        ``logger``: names (or a comma list, or classes), e.g. ``"tensorboard"``.
        """
        seeds = tuple(seeds)
        check_seed_count(seeds)
        loggers = resolve_loggers(logger)
        protocol, config = resolve_options(algo, options, protocol)
        return cls(algo, dataset_id, seeds, runs_dir, protocol, config, resume, overwrite,
                   quiet, workers, stack_seeds, loggers)
