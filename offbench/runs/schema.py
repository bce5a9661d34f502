"""What a run's files must hold before anything reads a number from them: one check per file.

The layout is :mod:`offbench.runs.files`'. This module only parses and checks (bytes in,
checked JSON out, else :class:`RunFileError` with the reason); finding run folders and
reading their bytes is the reader's business (:mod:`offbench.report.runs_index`). A file
is refused as a whole when any field a report uses has the wrong type (a bool is not a
number), is NaN, infinite or beyond a sane bound, is missing where it is required, or
names a path instead of an id; a complete run's JSONL files must end with a whole line.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from offbench.data.ids import parse_id
from offbench.errors import InvalidInputError
from offbench.runs.files import CONFIG, EVALS, METRICS, RECORD_FILES, SUMMARY, run_path
from offbench.runs.settings import MAX_SEEDS

# Beyond these a value is damage, not a result (the largest Atari returns are ~1e6).
MAX_ABS_SCORE = 1e12
MAX_UPDATES = 10**10
MAX_EPISODES = 10**6
MAX_SEED = 2**63 - 1
MAX_SECONDS = 1e9  # ~30 years of training
MAX_RATE = 1e12
# An algorithm is a registered name or ``package.module:Class``; never a path.
_ALGO = re.compile(r"^[A-Za-z_][A-Za-z0-9_.:\-]{0,199}$")
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


class RunFileError(ValueError):
    """Why a run cannot be used; ``incomplete``: it has not finished (no damage)."""

    def __init__(self, reason: str, incomplete: bool = False) -> None:
        super().__init__(reason)
        self.reason, self.incomplete = reason, incomplete
        self.ids: RunIds | None = None  # set once the config said which run this is


@dataclass(frozen=True)
class RunIds:
    """Which dataset, algorithm and seed a run is, as its files say and its folders agree."""

    dataset_id: str
    algo: str
    seed: int


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _number(value: Any, where: str, lo: float, hi: float, integer: bool = False) -> None:
    kind = "an integer" if integer else "a number"
    ok_type = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok_type:
        raise RunFileError(f"{where} is {_show(value)}, not {kind}")
    try:
        finite = math.isfinite(float(value))
    except OverflowError:
        finite = False
    if not finite or not lo <= value <= hi:
        raise RunFileError(f"{where} is {_show(value)}, not {kind} from {lo:g} to {hi:g}")


def _optional_number(obj: dict, key: str, where: str, lo: float, hi: float,
                     integer: bool = False) -> None:
    if obj.get(key) is not None:
        _number(obj[key], f"{where}{key}", lo, hi, integer)


def _optional_text(obj: dict, keys: tuple[str, ...], where: str) -> None:
    for key in keys:
        if obj.get(key) is not None and not isinstance(obj[key], str):
            raise RunFileError(f"{where}{key} is {_show(obj[key])}, not text")


def _optional_dict(obj: dict, key: str, where: str) -> dict:
    value = obj.get(key)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise RunFileError(f"{where}{key} is {_show(value)}, not an object")
    return value


def parse_json(raw: bytes | None, name: str) -> Any:
    """One JSON file's value; None when the file is missing."""
    if raw is None:
        return None
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise RunFileError(f"{name} is not valid JSON (cut off or overwritten?)") from None


def parse_jsonl(raw: bytes | None, name: str) -> list[dict[str, Any]]:
    """A complete run's JSONL file: every line one JSON object, the last one whole."""
    if raw is None:
        return []
    if raw and not raw.endswith(b"\n"):
        raise RunFileError(f"{name}: the last line is cut off (no newline at the end)")
    records = []
    for i, line in enumerate(raw.split(b"\n")[:-1], start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError):
            raise RunFileError(f"{name} line {i} is not valid JSON") from None
        if not isinstance(record, dict):
            raise RunFileError(f"{name} line {i} is {_show(record)}, not an object")
        _number(record.get("update"), f"{name} line {i}: update", 0, MAX_UPDATES, True)
        records.append(record)
    return records


def _check_protocol_fields(obj: dict, where: str) -> None:
    _optional_number(obj, "num_updates", where, 1, MAX_UPDATES, True)
    _optional_number(obj, "eval_every", where, 1, MAX_UPDATES, True)
    _optional_number(obj, "eval_episodes", where, 1, MAX_EPISODES, True)
    _optional_number(obj, "final_eval_episodes", where, 0, MAX_EPISODES, True)
    _optional_text(obj, ("precision", "split"), where)
    _optional_number(obj, "split_fraction", where, 0, 1)
    _optional_number(obj, "split_seed", where, 0, MAX_SEED, True)


def _check_machine(obj: dict, where: str) -> None:
    """The machine a run records (runs from before it was recorded have none)."""
    found = _optional_dict(obj, "machine", where)
    _optional_text(found, ("cpu", "arch", "torch_cpu_capability"), f"{where}machine.")
    flags = found.get("cpu_flags")
    if flags is not None and not (isinstance(flags, list)
                                  and all(isinstance(f, str) for f in flags)):
        raise RunFileError(f"{where}machine.cpu_flags is {_show(flags)}, not a list of names")


def _check_final_eval(summary: dict, where: str) -> None:
    """The final evaluation apart from the curve, where the protocol asked for one."""
    final = _optional_dict(summary, "final_eval", where)
    if not final:
        return
    at = f"{where}final_eval."
    _number(final.get("update"), f"{at}update", 0, MAX_UPDATES, True)
    _number(final.get("episodes"), f"{at}episodes", 1, MAX_EPISODES, True)
    _number(final.get("mean_return"), f"{at}mean_return", -MAX_ABS_SCORE, MAX_ABS_SCORE)
    for key in ("stderr", "normalized_stderr"):
        _optional_number(final, key, at, 0, MAX_ABS_SCORE)
    _optional_number(final, "normalized", at, -MAX_ABS_SCORE, MAX_ABS_SCORE)
    returns = final.get("returns")
    if not isinstance(returns, list) or len(returns) != final["episodes"]:
        raise RunFileError(f"{at}returns is {_show(returns)}, not its {final['episodes']} "
                           "episodes' returns")
    for r in returns:
        _number(r, f"{at}returns", -MAX_ABS_SCORE, MAX_ABS_SCORE)


def check_config(config: Any) -> dict[str, Any]:
    """``config.json``: an object whose fields the reports read have their types."""
    if not isinstance(config, dict):
        raise RunFileError(f"{CONFIG} is {_show(config)}, not an object")
    where = f"{CONFIG}: "
    if not isinstance(config.get("algo"), str):
        raise RunFileError(f"{where}algo is {_show(config.get('algo'))}, not a name")
    agent = _optional_dict(config, "config", where)
    _check_protocol_fields(agent, f"{where}config.")
    _optional_number(agent, "seed", f"{where}config.", 0, MAX_SEED, True)
    _optional_number(config, "seed", where, 0, MAX_SEED, True)
    _check_protocol_fields(_optional_dict(config, "protocol", where), f"{where}protocol.")
    dataset = _optional_dict(config, "dataset", where)
    _optional_text(dataset, ("id", "sha256", "env_id", "ref_min_source", "ref_max_source"),
                   f"{where}dataset.")
    for key in ("ref_min_score", "ref_max_score"):
        _optional_number(dataset, key, f"{where}dataset.", -MAX_ABS_SCORE, MAX_ABS_SCORE)
    _optional_text(config, ("dataset_id", "dataset_sha256", "algo_class", "offbench_version",
                            "git_commit"), where)
    _check_machine(config, where)
    return config


def check_summary(summary: Any) -> dict[str, Any]:
    """``summary.json`` of a finished run (a missing one or another status: incomplete)."""
    if summary is None:
        raise RunFileError("incomplete: no summary.json (still running, interrupted or failed)",
                           incomplete=True)
    if not isinstance(summary, dict):
        raise RunFileError(f"{SUMMARY} is {_show(summary)}, not an object")
    if summary.get("status") != "complete":
        raise RunFileError(f"incomplete: summary status is {_show(summary.get('status'))}",
                           incomplete=isinstance(summary.get("status"), str))
    where = f"{SUMMARY}: "
    _optional_number(summary, "num_updates", where, 1, MAX_UPDATES, True)
    _optional_number(summary, "final_update", where, 0, MAX_UPDATES, True)
    _optional_number(summary, "stacked_seeds", where, 1, MAX_SEEDS, True)
    for key in ("seed_updates_per_s", "updates_per_s"):
        _optional_number(summary, key, where, 0, MAX_RATE)
    _optional_number(summary, "wall_time_s", where, 0, MAX_SECONDS)
    for key in ("final_last3_return", "final_last3_normalized"):
        _optional_number(summary, key, where, -MAX_ABS_SCORE, MAX_ABS_SCORE)
    _optional_text(summary, ("dataset_id", "dataset_sha256"), where)
    _check_machine(summary, where)
    _check_final_eval(summary, where)
    return summary


def check_evals(evals: list[dict[str, Any]], summary: dict[str, Any]) -> list[dict[str, Any]]:
    """``evals.jsonl``: finite scores at increasing updates, the last one the run's end."""
    if not evals:
        raise RunFileError(f"incomplete: no evaluations in {EVALS}")
    for i, e in enumerate(evals, start=1):
        where = f"{EVALS} record {i}: "
        _number(e.get("mean_return"), f"{where}mean_return", -MAX_ABS_SCORE, MAX_ABS_SCORE)
        _optional_number(e, "normalized", where, -MAX_ABS_SCORE, MAX_ABS_SCORE)
        returns = e.get("returns", [])
        if not isinstance(returns, list) or len(returns) > MAX_EPISODES:
            raise RunFileError(f"{where}returns is {_show(returns)}, not a list of returns")
        for r in returns:
            _number(r, f"{where}returns", -MAX_ABS_SCORE, MAX_ABS_SCORE)
    updates = [e["update"] for e in evals]
    if any(b <= a for a, b in zip(updates, updates[1:], strict=False)):
        raise RunFileError(f"{EVALS}: updates {updates[:6]} are not increasing")
    end = summary.get("final_update", summary.get("num_updates"))
    if end is not None and updates[-1] != end:
        raise RunFileError(f"{EVALS}: the last evaluation is at update {updates[-1]}, "
                           f"{SUMMARY} says the run ended at {end} (lines lost?)")
    return evals


def _dataset_id(config: dict, summary: dict | None) -> str | None:
    ds = config.get("dataset") or {}
    return ds.get("id") or config.get("dataset_id") or (summary or {}).get("dataset_id")


def folder_seed(name: str) -> int | None:
    """The seed a ``seed<k>`` folder name says, else None."""
    return int(name[4:]) if name.startswith("seed") and name[4:].isdigit() else None


def run_ids(config: dict[str, Any], summary: Any, folders: tuple[str, str, str]) -> RunIds:
    """The run's ids from its files (a safe dataset id and algorithm name, an integer
    seed), which must be the ``<dataset>/<algo>/seed<k>`` folders it lies in."""
    seed = (config.get("config") or {}).get("seed", config.get("seed"))
    if seed is None:
        seed = folder_seed(folders[2])  # runs from before the seed was recorded
    if seed is None:
        raise RunFileError(f"{CONFIG}: no seed")
    algo = config["algo"]
    if not _ALGO.fullmatch(algo) or ".." in algo:
        raise RunFileError(f"{CONFIG}: algo {_show(algo)} is not an algorithm name")
    did = _dataset_id(config, summary if isinstance(summary, dict) else None)
    if did is None:
        raise RunFileError(f"{CONFIG}: no dataset id")
    try:
        parse_id(did)
    except InvalidInputError as exc:
        raise RunFileError(f"{CONFIG}: {str(exc).partition(': use ')[0]}") from None
    expected = run_path("", did, algo, seed).parts
    if expected != folders:
        raise RunFileError(f"its files name {did} / {algo} / seed {seed}, whose folder is "
                           f"{'/'.join(expected)}, not {'/'.join(folders)}")
    return RunIds(did, algo, seed)


def folder_files(run_dir: Path) -> dict[str, bytes | None]:
    """The bytes of a run folder's files (None: missing or unreadable)."""
    files: dict[str, bytes | None] = {}
    for name in RECORD_FILES:
        try:
            files[name] = (run_dir / name).read_bytes()
        except OSError:
            files[name] = None
    return files


def damage(run_dir: Path) -> str | None:
    """Why a run folder that says it is complete cannot be used (None: it can, or it
    is merely unfinished)."""
    try:
        check_run(folder_files(run_dir), tuple(run_dir.parts[-3:]))
    except RunFileError as exc:
        return None if exc.incomplete else exc.reason
    return None


def check_run(files: dict[str, bytes | None], folders: tuple[str, str, str]
              ) -> tuple[RunIds, dict[str, Any], dict[str, Any], list[dict[str, Any]]]:
    """(ids, config, summary, evals) of a complete run from its files' bytes (None: the
    file is missing), or :class:`RunFileError`; ``folders``: its last three folder names."""
    config = parse_json(files.get(CONFIG), CONFIG)
    if config is None:  # a folder made a moment ago has none yet
        raise RunFileError(f"no {CONFIG}", incomplete=files.get(SUMMARY) is None)
    config = check_config(config)
    summary_raw = parse_json(files.get(SUMMARY), SUMMARY)
    ids = run_ids(config, summary_raw, folders)
    try:
        summary = check_summary(summary_raw)
        evals = check_evals(parse_jsonl(files.get(EVALS), EVALS), summary)
        parse_jsonl(files.get(METRICS), METRICS)
    except RunFileError as exc:
        exc.ids = ids
        raise
    return ids, config, summary, evals
