"""When an existing run folder may be reused, resumed or replaced: the one set of rules.

A complete run is reused as it is, only on the same data and the same protocol; an
unfinished one is resumed only when it holds the very run asked for (same algorithm,
dataset file, protocol and agent config); anything else is refused with the flag that
continues it, replaces it (``--overwrite``) or avoids it (another folder).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from offbench.agents.config import recorded_config
from offbench.errors import BadProtocolError, DamagedDataError, OffbenchError
from offbench.runs.checkpoint import load_checkpoint
from offbench.runs.files import (
    CHECKPOINT,
    CONFIG,
    SUMMARY,
    damaged,
    has_run_files,
    is_complete,
    read_json,
    run_path,
)
from offbench.runs.settings import (
    COMPARED,
    DEFAULTS,
    PROTOCOL_KEYS,
    spelled,
    with_split_defaults,
)
from offbench.runs.store import has_file, run_json


def resume_point(run_dir: Path) -> tuple[int, bool] | None:
    """(checkpointed update, complete) of a run folder, or None when it has no checkpoint."""
    if not (run_dir / CHECKPOINT).exists():
        return None
    return load_checkpoint(run_dir / CHECKPOINT)["update"], is_complete(run_dir)


def standing(algo: str, config: Any, protocol: Any, dataset, run_dir: Path
             ) -> tuple[str, int]:
    """Where a folder stands for a plain ``offbench eval`` (no --resume, no --overwrite):
    ("empty", 0), ("complete", n) for a finished run of the same run, else refused
    with the flag that continues or replaces it. Reads only."""
    if not has_run_files(run_dir):
        return "empty", 0
    update = None
    if (run_dir / CHECKPOINT).exists():
        ckpt = load_checkpoint(run_dir / CHECKPOINT)
        update = ckpt["update"]
        differ = run_difference(run_dir, algo, config, protocol, dataset, ckpt)
        if differ:
            raise OffbenchError(
                f"{run_dir} already holds a run with other options ({_told(*differ)}); pass "
                "--overwrite to replace it, or another --out")
        if update == protocol.num_updates and is_complete(run_dir):
            return "complete", update
    at = f"checkpoint at update {update}" if update is not None else "no checkpoint yet"
    raise OffbenchError(
        f"{run_dir} holds an unfinished run ({at}); pass --resume to continue it, "
        "--overwrite to start it again, or another --out")


def run_difference(run_dir: Path, algo: str, config: Any, protocol: Any, dataset,
                   ckpt: dict[str, Any] | None = None) -> tuple[str, Any, Any] | None:
    """The first field in which a run folder holds another run than the one asked for:
    (field, the run's value, the value asked for), or None when it is the same run.

    Compared, in this order: the algorithm, the dataset id, the dataset's sha256 (the
    file installed now against the one the run trained on), the run protocol (all but
    num_updates, which a resume may extend) and the agent config, as ``config.json``
    records them and then, given ``ckpt``, as the checkpoint does (a field a record lacks
    whose default changed since counts as its old default). A ``config.json`` that
    is missing, unreadable or of the wrong shape is damage (raised), never trained past.
    The one comparison behind ``--resume``, a plain rerun's standing and the sweep's
    resumed cells (its workers resume through ``run_seeds``).
    """
    asked = _identity(algo, dataclasses.asdict(config), dataclasses.asdict(protocol),
                      {"id": dataset.id, "sha256": dataset.sha256})
    have_algo, have_config, have_protocol, have_dataset = _recorded(run_dir / CONFIG)
    # A field the run lacks is compared as the value it trained with (IQL's policy).
    then = type(config)
    records = [_identity(have_algo, recorded_config(then, have_config), have_protocol,
                         have_dataset)]
    if ckpt is not None:
        records.append(_identity(ckpt["algo"], recorded_config(then, ckpt["config"]),
                                 ckpt.get("protocol") or {}))
    for record in records:
        for name, have in record.items():
            if name in asked and have != asked[name]:
                return name, have, asked[name]
    return None


def check_same_run(run_dir: Path, algo: str, config: Any, protocol: Any, dataset,
                   ckpt: dict[str, Any] | None = None) -> None:
    """Refuse to resume a folder holding another run (:func:`run_difference`), in one line
    naming the field, both values and the fix."""
    differ = run_difference(run_dir, algo, config, protocol, dataset, ckpt)
    if differ is None:
        return
    name, have = differ[:2]
    if name == "dataset sha256":
        fix = "reinstall the data it trained on"
    elif name in ("algo", "dataset"):
        fix = f"resume with --{name} {have}"
    else:
        fix = f"resume with {spelled(name, have)}"
    raise BadProtocolError(
        f"cannot resume {run_dir}: {_told(*differ)}; {fix}, or start a new run with another "
        "--out (or --overwrite to replace this one)")


def _told(name: str, have: Any, want: Any) -> str:
    if name == "dataset sha256":  # 16 hex digits tell two files apart; 64 fill the line
        have, want = (v[:16] if isinstance(v, str) else v for v in (have, want))
        return (f"the run's dataset has sha256 {have}..., the dataset installed under "
                f"that id now {want}...")
    return f"the run's {name} is {have!r}, this command asks for {want!r}"


def _identity(algo: Any, config: dict, protocol: dict, dataset: dict | None = None
              ) -> dict[str, Any]:
    """What makes two runs the same run, flat and as JSON types (config.json holds lists
    where the config holds tuples), in the order a difference is named."""
    out = {"algo": algo}
    if dataset is not None:
        out.update({"dataset": dataset["id"], "dataset sha256": dataset["sha256"]})
    protocol = {**DEFAULTS, **with_split_defaults(protocol)}  # a field a run lacks was off
    out.update({k: v for k, v in protocol.items() if k in PROTOCOL_KEYS and k != "num_updates"})
    out.update({k: v for k, v in sorted(config.items()) if k not in PROTOCOL_KEYS})
    return json.loads(json.dumps(out, default=str))


def _recorded(path: Path) -> tuple[Any, dict, dict, dict]:
    """(algo, config, protocol, dataset) of a run's ``config.json``, or the damage named."""
    if not path.is_file():
        raise damaged(path, "missing")
    record = read_json(path)
    kinds = {"algo": str, "config": dict, "protocol": dict, "dataset": dict}
    bad = [k for k, t in kinds.items()
           if not isinstance(record.get(k) if isinstance(record, dict) else None, t)]
    if not bad:
        dataset = record["dataset"]
        bad = [f"dataset.{k}" for k, t in (("id", str), ("sha256", str | None))
               if k not in dataset or not isinstance(dataset[k], t)]
    if bad:
        raise damaged(path, f"missing or wrong '{bad[0]}'")
    return record["algo"], record["config"], record["protocol"], record["dataset"]


def recorded_protocol(run_dir: Path) -> dict[str, Any]:
    """What a complete run's config says of the fields a score depends on (a run from
    before ``precision`` existed is fp32, one from before the split trained on all the
    data); reads folders and archives alike."""
    config = run_json(run_dir, CONFIG) if has_file(run_dir, CONFIG) else {}
    proto = dict(config.get("protocol") or {}) if isinstance(config, dict) else {}
    summary = run_json(run_dir, SUMMARY)
    if isinstance(summary, dict) and summary.get("num_updates") is not None:
        proto["num_updates"] = summary["num_updates"]
    proto.setdefault("precision", "fp32")
    proto = {**DEFAULTS, **with_split_defaults(proto)}
    return {k: proto.get(k) for k in COMPARED}


def protocol_difference(run_dir: Path, protocol: Any) -> tuple[str, Any, Any] | None:
    """The first field a score depends on in which a complete run differs from
    ``protocol``: (field, the run's value, the value asked for), or None."""
    have = recorded_protocol(run_dir)
    for k in COMPARED:
        if have[k] is not None and have[k] != getattr(protocol, k):
            return k, have[k], getattr(protocol, k)
    return None


def check_reusable(path: Path, dataset, protocol, need_checkpoint: bool) -> None:
    """A complete run is reused only on the same data and, given one, the same protocol."""
    if run_json(path, SUMMARY).get("dataset_sha256") != dataset.sha256:
        raise DamagedDataError(
            f"run {path} was trained on another version of {dataset.id} (sha256 differs); "
            "delete it or pass another --runs folder"
        )
    differ = None if protocol is None else protocol_difference(path, protocol)
    if differ:
        k, have, want = differ
        raise BadProtocolError(
            f"run {path} has {k} = {have}, this command asks for {want}; "
            f"ask for {have} to reuse it, or pass another --runs folder to train "
            "the new protocol beside it"
        )
    if need_checkpoint and not has_file(path, CHECKPOINT):
        raise DamagedDataError(
            f"run {path} is complete but has no {CHECKPOINT} (only a run trained here keeps "
            "one); pass another --runs folder to train runs with checkpoints"
        )


def missing_seeds(algo: str, dataset_id: str, seeds: list[int], runs_dir: str | Path
                  ) -> list[int]:
    """The seeds of ``algo`` with no complete run under ``runs_dir`` (folder or archive)."""
    return [s for s in seeds if not has_file(run_path(runs_dir, dataset_id, algo, s), SUMMARY)]


def can_resume(run_dir: Path) -> bool:
    """Whether an unfinished run holds a checkpoint to continue from."""
    return (run_dir / CHECKPOINT).exists()
