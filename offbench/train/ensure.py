"""How report commands get the runs they need: ``run_seeds``, never twice.

A complete run already on disk is reused as it is; an interrupted one is continued from
its checkpoint (``resume=True``). Report code reads runs; this is where it asks for them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from offbench.errors import DamagedDataError, InvalidInputError


def options_for(algos: list[str], overrides: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per algorithm, the ``--set`` options its config or the run protocol has (e.g.
    ``rnd_updates`` only for DIQL); an option none of them knows is an error."""
    import dataclasses

    from offbench.agents import config_class, config_options, get_algo
    from offbench.train.protocol import RunProtocol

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


def ensure_runs(algo: str, dataset, seeds: list[int], runs_dir: str | Path,
                overrides: dict[str, Any], quiet: bool = True,
                need_checkpoint: bool = False) -> list[Path]:
    """Run folders of ``algo`` x ``seeds`` on ``dataset``, training only the missing ones.

    A complete run (``summary.json``) is never retrained, even without its checkpoint
    (committed runs have none); ``need_checkpoint`` makes that an error instead.
    """
    from offbench.train.runs import CHECKPOINT, SUMMARY, read_json, run_path
    from offbench.train.seeds import run_seeds

    paths = {s: run_path(runs_dir, dataset.id, algo, s) for s in seeds}
    todo = []
    for seed, p in paths.items():
        if not (p / SUMMARY).exists():
            todo.append(seed)
        elif read_json(p / SUMMARY).get("dataset_sha256") != dataset.sha256:
            raise DamagedDataError(
                f"run {p} was trained on another version of {dataset.id} (sha256 differs); "
                "delete it or pass another --runs folder"
            )
        elif need_checkpoint and not (p / CHECKPOINT).exists():
            raise DamagedDataError(
                f"run {p} is complete but has no {CHECKPOINT} (checkpoints are not committed); "
                "delete the run folder to retrain it, or pass another --runs folder"
            )
    if todo:
        run_seeds(algo, dataset.id, todo, runs_dir, overrides, resume=True, quiet=quiet)
    return [paths[s] for s in seeds]
