"""How report commands get the runs they need: ``run_seeds``, never twice.

A complete run already on disk is reused as it is; an interrupted one is continued from
its checkpoint (``resume=True``); the rules are :mod:`offbench.runs.reuse`'s. Report code
reads runs; this is where it asks for them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from offbench.agents import config_class, config_options, get_algo
from offbench.errors import InvalidInputError
from offbench.runs import check_reusable, damage, missing_seeds, run_path
from offbench.train.protocol import RunProtocol
from offbench.train.request import TrainRequest
from offbench.train.seeds import run_seeds


def options_for(algos: list[str], overrides: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per algorithm, the ``--set`` options its config or the run protocol has (e.g.
    ``rnd_updates`` only for DIQL); an option none of them knows is an error."""
    protocol = {f.name for f in dataclasses.fields(RunProtocol)}
    names = {a: {o["name"] for o in config_options(config_class(get_algo(a)))} | protocol
             for a in algos}
    unknown = sorted(k for k in overrides if not any(k in n for n in names.values()))
    if unknown:
        raise InvalidInputError(
            f"option {unknown[0]!r} is not an option of {', '.join(algos)}; see "
            "`offbench eval --algo NAME --list-options`"
        )
    return {a: {k: v for k, v in overrides.items() if k in names[a]} for a in algos}


def ensure_runs(request: TrainRequest, dataset, need_checkpoint: bool = False,
                allow_mixed: bool = False) -> list[Path]:
    """Run folders of ``request``'s algorithm x seeds on ``dataset`` (loaded; its id is the
    request's), training only the missing ones, as ``request`` asks.

    A complete run is never retrained, even without its checkpoint (committed runs have
    none); ``need_checkpoint`` makes that an error, and a complete run of another
    protocol than the request's is one too (never silently reused), unless
    ``allow_mixed``.
    """
    algo, runs_dir = request.algo, request.runs_dir
    paths = {s: run_path(runs_dir, dataset.id, algo, s) for s in request.seeds}
    todo = missing_seeds(algo, dataset.id, list(request.seeds), runs_dir)
    for seed, p in paths.items():
        # a damaged complete run is left as it is: the report reading it lists it excluded
        if seed not in todo and damage(p) is None:
            check_reusable(p, dataset, None if allow_mixed else request.protocol,
                           need_checkpoint)
    if todo:
        run_seeds(dataclasses.replace(request, seeds=tuple(todo)))
    return [paths[s] for s in request.seeds]
