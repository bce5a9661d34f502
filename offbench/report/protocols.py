"""Like-for-like: runs are compared, ranked or scored together only under one protocol.

A run's protocol, for this purpose, is what moves its score: updates, evaluation cadence
and episodes, precision (runs without one are fp32), the final evaluation's episodes
(runs without one have none), the split trained on (runs without one trained on all the
data) and the dataset's sha256. ``log_every``
only thins the metrics log and is left out. Runs that differ are refused together unless
the caller allows mixing, and the refusal names which runs differ and how, e.g.
``dql seeds 0-4: 10000 updates; diql seeds 0-4: 3000 updates``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from offbench.errors import BadProtocolError
from offbench.flags import flag_for
from offbench.report.runs_index import Run, algo_folder, scan_runs
from offbench.runs import COMPARED, DEFAULTS, SPLIT_DEFAULTS, with_split_defaults
from offbench.train.protocol import RunProtocol

KEYS = ("num_updates", "eval_every", "eval_episodes", "precision", "final_eval_episodes",
        "split", "split_fraction", "split_seed", "dataset_sha256")
# How each command narrows the runs it reads, for the refusals' fixes.
SELECT = {"compare": "compare fewer --algos", "leaderboard build": "pick --datasets",
          "qerror": "pick --algos and --seeds", "compare --run-missing": "compare fewer --algos"}
# The protocol flags of compare --run-missing and qerror (precision: --set precision).
COMMAND_FLAGS = ("--steps", "--eval-every", "--eval-episodes")


def protocol_of(run: Run) -> dict[str, Any]:
    """The fields of ``KEYS`` for one run."""
    proto = with_split_defaults(run.protocol)  # runs from before the split: all the data
    return {"num_updates": proto.get("num_updates"), "eval_every": proto.get("eval_every"),
            "eval_episodes": proto.get("eval_episodes"),
            "precision": proto.get("precision") or "fp32",
            # runs without one (v1's) had no final evaluation
            "final_eval_episodes": proto.get("final_eval_episodes", DEFAULTS["final_eval_episodes"]),
            **{k: proto[k] for k in SPLIT_DEFAULTS},
            "dataset_sha256": run.dataset_sha256}


def _word(key: str, value: Any) -> str:
    if key == "num_updates":
        return f"{value} updates"
    if key == "eval_every":
        return f"eval every {value}"
    if key == "eval_episodes":
        return f"{value} eval episodes"
    if key == "dataset_sha256":
        return f"data sha256 {str(value)[:12]}"
    if key == "final_eval_episodes":
        return f"final eval of {value} episodes" if value else "no final eval"
    if key in SPLIT_DEFAULTS:
        return f"{key} {value}"
    return str(value)


def describe(proto: dict[str, Any], keys: tuple[str, ...] = KEYS) -> str:
    """``10000 updates, eval every 500, 10 eval episodes, fp32`` (the given keys only)."""
    return ", ".join(_word(k, proto[k]) for k in keys if k in proto)


def seed_ranges(seeds: list[int]) -> str:
    """[0, 1, 2, 4] -> '0-2,4' (the ``--seeds`` syntax)."""
    spans: list[list[int]] = []
    for s in sorted(set(seeds)):
        if spans and spans[-1][1] == s - 1:
            spans[-1][1] = s
        else:
            spans.append([s, s])
    return ",".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


def who(runs: list[Run]) -> str:
    """'dql seeds 0-4, diql seeds 0-2' (algorithms in the order met)."""
    by_algo: dict[str, list[int]] = {}
    for run in runs:
        by_algo.setdefault(run.algo, []).append(run.seed)
    return ", ".join(f"{a} seed{'s' if len(set(s)) > 1 else ''} {seed_ranges(s)}"
                     for a, s in by_algo.items())


def _key(proto: dict[str, Any]) -> tuple:
    return tuple(str(proto[k]) for k in KEYS)


def mixed(runs: list[Run]) -> str | None:
    """None when every run shares one protocol, else which runs differ and how."""
    groups: dict[tuple, list[Run]] = {}
    protos: dict[tuple, dict[str, Any]] = {}
    for run in runs:
        p = protocol_of(run)
        groups.setdefault(_key(p), []).append(run)
        protos[_key(p)] = p
    if len(groups) < 2:
        return None
    differ = tuple(k for k in KEYS if len({str(p[k]) for p in protos.values()}) > 1)
    parts = []
    for key in sorted(groups, key=lambda k: (-len(groups[k]), k)):
        parts.append(f"{who(groups[key])}: {describe(protos[key], differ)}")
    return "; ".join(parts)


def check_like_for_like(runs: list[Run], where: str, allow_mixed: bool,
                        command: str) -> str | None:
    """Refuse runs of several protocols (one line naming them); with ``allow_mixed`` the
    same description is returned, for the output to say what was mixed."""
    found = mixed(runs)
    if found and not allow_mixed:
        raise BadProtocolError(
            f"{command} refuses to mix protocols on {where}: {found}; retrain to one "
            f"protocol, {SELECT.get(command, 'select other runs')}, or pass --allow-mixed"
        )
    return found


def existing_runs(runs_dir: str | Path, dataset, algos: list[str],
                  seeds: list[int] | None = None) -> list[Run]:
    """Complete runs of ``algos`` (and ``seeds``) on ``dataset`` already under ``runs_dir``."""
    if not Path(runs_dir).is_dir():
        return []
    index = scan_runs(runs_dir, expected_sha={dataset.id: dataset.sha256})
    folders = {algo_folder(a): a for a in algos}
    return [r for r in index.runs if r.dataset_id == dataset.id
            and (r.algo in algos or r.path.parent.name in folders)
            and (seeds is None or r.seed in seeds)]


def planned_protocol(existing: list[Run], overrides: dict[str, Any], where: str,
                     allow_mixed: bool, command: str):
    """The ``RunProtocol`` missing runs train with: the existing runs' own, with flags the
    user gave on top; a flag that would make them differ is refused (unless mixing is
    allowed), naming the runs and the flag."""
    check_like_for_like(existing, where, allow_mixed, command)
    asked, _ = RunProtocol.from_overrides(overrides)
    given = {k for k in overrides if k in {f.name for f in dataclasses.fields(RunProtocol)}}
    if not existing or mixed(existing):
        return asked
    ref = protocol_of(existing[0])
    theirs = {k: ref[k] for k in COMPARED if ref[k] is not None}
    plan = dataclasses.replace(asked, **{k: v for k, v in theirs.items() if k not in given})
    clash = [k for k in theirs if k in given and getattr(plan, k) != theirs[k]]
    if clash and not allow_mixed:
        k = clash[0]
        flag = flag_for(k, COMMAND_FLAGS)
        raise BadProtocolError(
            f"{command} on {where}: the runs there ({who(existing)}) have {_word(k, theirs[k])}, {flag} asks for "
            f"{_word(k, getattr(plan, k))}; drop {flag} to match them, pass another "
            "--runs folder for the new protocol, or --allow-mixed"
        )
    return plan
