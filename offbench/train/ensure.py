"""How report commands get the runs they need: ``run_seeds``, never twice.

A complete run already on disk is reused as it is; an interrupted one is continued from
its checkpoint (``resume=True``). Report code reads runs; this is where it asks for them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from offbench.errors import BadProtocolError, DamagedDataError, InvalidInputError
from offbench.train.run_store import has_file, run_json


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


# The protocol fields a score depends on (log_every only thins the metrics log).
COMPARED = ("num_updates", "eval_every", "eval_episodes", "precision")


def recorded_protocol(run_dir: Path) -> dict[str, Any]:
    """What a complete run's ``config.json`` says of the fields a score depends on
    (a run from before ``precision`` existed is fp32)."""
    from offbench.train.runs import CONFIG, SUMMARY

    config = run_json(run_dir, CONFIG) if has_file(run_dir, CONFIG) else {}
    proto = dict(config.get("protocol") or {}) if isinstance(config, dict) else {}
    summary = run_json(run_dir, SUMMARY)
    if isinstance(summary, dict) and summary.get("num_updates") is not None:
        proto["num_updates"] = summary["num_updates"]
    proto.setdefault("precision", "fp32")
    return {k: proto.get(k) for k in COMPARED}



def _check_reusable(path: Path, dataset, protocol, need_checkpoint: bool) -> None:
    """A complete run is reused only on the same data and, given one, the same protocol."""
    from offbench.train.runs import CHECKPOINT, SUMMARY

    if run_json(path, SUMMARY).get("dataset_sha256") != dataset.sha256:
        raise DamagedDataError(
            f"run {path} was trained on another version of {dataset.id} (sha256 differs); "
            "delete it or pass another --runs folder"
        )
    if protocol is not None:
        have = recorded_protocol(path)
        differ = [k for k in COMPARED if have[k] is not None and have[k] != getattr(protocol, k)]
        if differ:
            k = differ[0]
            raise BadProtocolError(
                f"run {path} has {k} = {have[k]}, this command asks for {getattr(protocol, k)}; "
                f"ask for {have[k]} to reuse it, or pass another --runs folder to train "
                "the new protocol beside it"
            )
    if need_checkpoint and not has_file(path, CHECKPOINT):
        raise DamagedDataError(
            f"run {path} is complete but has no {CHECKPOINT} (only a run trained here keeps "
            "one); pass another --runs folder to train runs with checkpoints"
        )


def missing_seeds(algo: str, dataset_id: str, seeds: list[int], runs_dir: str | Path
                  ) -> list[int]:
    """The seeds of ``algo`` with no complete run under ``runs_dir``."""
    from offbench.train.runs import SUMMARY, run_path

    return [s for s in seeds if not has_file(run_path(runs_dir, dataset_id, algo, s), SUMMARY)]


def ensure_runs(algo: str, dataset, seeds: list[int], runs_dir: str | Path,
                overrides: dict[str, Any], quiet: bool = True,
                need_checkpoint: bool = False, protocol=None,
                allow_mixed: bool = False) -> list[Path]:
    """Run folders of ``algo`` x ``seeds`` on ``dataset``, training only the missing ones.

    Missing runs train with ``protocol`` (a ``RunProtocol``; default: the protocol keys of
    ``overrides`` over the defaults). A complete run is never retrained, even without its
    checkpoint (committed runs have none); ``need_checkpoint`` makes that an error, and
    with ``protocol`` a complete run of another protocol is one too (never silently
    reused), unless ``allow_mixed``.
    """
    from offbench.train.run_schema import damage
    from offbench.train.runs import run_path
    from offbench.train.seeds import run_seeds

    paths = {s: run_path(runs_dir, dataset.id, algo, s) for s in seeds}
    todo = missing_seeds(algo, dataset.id, seeds, runs_dir)
    for seed, p in paths.items():
        # a damaged complete run is left as it is: the report reading it lists it excluded
        if seed not in todo and damage(p) is None:
            _check_reusable(p, dataset, None if allow_mixed else protocol, need_checkpoint)
    if todo:
        run_seeds(algo, dataset.id, todo, runs_dir, overrides, protocol=protocol, resume=True,
                  quiet=quiet)
    return [paths[s] for s in seeds]
