"""Run folders: what a run leaves behind, and the primitives every reader and writer uses.

    <out>/<dataset id, '/' -> '__'>/<algo>/seed<k>/
        config.json     agent config, run protocol, algo, dataset id + sha256, versions
        metrics.jsonl   one line per log interval: {"update": u, <metric>: mean, ...}
        evals.jsonl     one line per evaluation: {"update", "returns", "mean_return", "normalized"}
        checkpoint.pt   agent + optimizer + RNG state at the last evaluation (for --resume)
        weights.pt      instead of checkpoint.pt in a packed run (``leaderboard pack
                        --keep-weights``): the final networks only, enough to act and
                        to be scored by ``offbench ope``, not to resume
        summary.json    written last; a run without it is incomplete
        .lock           held while a process writes the folder
        tb/             with --logger tensorboard: one TensorBoard event file (a copy of
                        the JSONL; see offbench.train.loggers)

These names are known here only: every other module uses the constants (through
:mod:`offbench.runs`). Kept free of torch, so the CLI can name run files fast.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

from filelock import FileLock, Timeout

from offbench.errors import BusyError, DamagedDataError, InvalidInputError
from offbench.fs import atomic_write, make_dirs

CONFIG = "config.json"
METRICS = "metrics.jsonl"
EVALS = "evals.jsonl"
CHECKPOINT = "checkpoint.pt"
SUMMARY = "summary.json"
WEIGHTS = "weights.pt"
LOCK = ".lock"
TB_DIR = "tb"  # <run_dir>/tb/: the TensorBoard event file of one seed
RUN_FILES = (CONFIG, METRICS, EVALS, CHECKPOINT, SUMMARY)
# A run's record: what reports read and an archive keeps (no checkpoint).
RECORD_FILES = (CONFIG, EVALS, METRICS, SUMMARY)
# What an archive may hold: the record and, kept by ``pack --keep-weights``, the weights.
PACKED_FILES = (*RECORD_FILES, WEIGHTS)
# One seed's run files: name -> bytes (config, metrics, evals, checkpoint, summary, and a
# logger's files by their path in the run folder, e.g. "tb/events.out.tfevents...").
RunFiles = dict[str, bytes]


class History(NamedTuple):
    """The records a run's JSONL files hold when a logger opens, oldest first."""

    metrics: list[dict[str, Any]]
    evals: list[dict[str, Any]]


def run_path(out: str | Path, dataset_id: str, algo: str, seed: int) -> Path:
    """Where one seed's run of ``algo`` on ``dataset_id`` lives under ``out``."""
    safe_algo = algo.replace(":", ".").replace("/", "_")
    return Path(out) / dataset_id.replace("/", "__") / safe_algo / f"seed{seed}"


def ensure_writable(out: str | Path) -> Path:
    """Create ``out`` and prove a file can be written there, or fail with one line."""
    path = Path(out)
    try:
        make_dirs(path)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InvalidInputError(
            f"cannot write runs to '{out}' ({reason}); pass a writable --out"
        ) from None
    return path


def write_json(path: Path, obj: Any) -> None:
    atomic_write(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def read_json(path: Path) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise damaged(path, f"unreadable JSON ({type(exc).__name__})") from None


def append_jsonl(path: Path, record: dict[str, Any]) -> None:
    """Append one complete line (a crash can only cut the last line, which readers skip)."""
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")


def read_jsonl(path: Path, strict: bool = False) -> list[dict[str, Any]]:
    """Every complete record of a JSONL file; a cut-off last line (no newline) is ignored.

    ``strict``: a complete line that is not a record with an integer ``update`` is damage.
    """
    if not path.exists():
        return []
    return parse_jsonl(path.read_bytes(), strict, path)


def parse_jsonl(data: bytes | None, strict: bool = False, path: Path | None = None
                ) -> list[dict[str, Any]]:
    """:func:`read_jsonl` of a file's bytes (None: no file, no records); ``path`` names
    the file in a ``strict`` error."""
    records: list[dict[str, Any]] = []
    if data is None:
        return records
    lines = data.decode("utf-8", errors="replace").split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if isinstance(record, dict) and type(record.get("update")) is int:
            records.append(record)
        elif strict and i < len(lines) - 1:
            raise damaged(path, f"line {i + 1} is not a run record")
    return records


def damaged(path: Path, what: str) -> DamagedDataError:
    return DamagedDataError(
        f"{path} is damaged ({what}); pass --overwrite to start the run again, or delete "
        f"{Path(path).parent}"
    )


@contextlib.contextmanager
def locked(run_dirs: list[Path]) -> Iterator[None]:
    """Hold every run folder's lock, or fail at once with :class:`BusyError`."""
    with contextlib.ExitStack() as stack:
        for run_dir in run_dirs:
            ensure_writable(run_dir)
            lock = FileLock(str(Path(run_dir) / LOCK), timeout=0)
            try:
                stack.enter_context(lock)
            except Timeout:
                raise BusyError(
                    f"{run_dir} is being written by another offbench process; wait for it "
                    "to finish or pass another --out"
                ) from None
        yield


def is_complete(run_dir: Path) -> bool:
    """Whether a run folder is complete: its summary is written last, so it says so."""
    return (Path(run_dir) / SUMMARY).exists()


def has_run_files(run_dir: Path) -> bool:
    """Whether a folder holds any run file (a run, complete or not)."""
    return any((Path(run_dir) / name).exists() for name in RUN_FILES)


def read_run_files(run_dir: Path, names: tuple[str, ...] = RUN_FILES,
                   logs: bool = False) -> RunFiles:
    """The bytes of the run files ``names`` a folder has; ``logs``: with the TensorBoard
    logger's event files (``tb/<name>``) when it wrote some."""
    files = {name: (run_dir / name).read_bytes() for name in names
             if (run_dir / name).exists()}
    tb = run_dir / TB_DIR
    if logs and tb.is_dir():
        files.update({f"{TB_DIR}/{p.name}": p.read_bytes() for p in sorted(tb.iterdir())
                      if p.is_file()})
    return files


def write_run_files(dirs: Mapping[int, Path], files: Mapping[int, RunFiles]) -> None:
    """Write run files into their folders (``dirs[k]`` gets ``files[k]``): each file
    atomically, the summary last (a run without it is incomplete), under the locks."""
    with locked(list(dirs.values())):
        for key, run_files in files.items():
            for name, data in run_files.items():
                if name != SUMMARY:
                    atomic_write(dirs[key] / name, data)
            _drop_stale_logs(dirs[key], run_files)
            if SUMMARY in run_files:
                atomic_write(dirs[key] / SUMMARY, run_files[SUMMARY])


def _drop_stale_logs(run_dir: Path, run_files: RunFiles) -> None:
    """A logger's earlier event files in the run folder (an earlier, interrupted run):
    the written one was rebuilt from the whole JSONL, so they would repeat updates."""
    if not any(name.startswith(f"{TB_DIR}/") for name in run_files):
        return
    for path in (run_dir / TB_DIR).iterdir():
        if path.is_file() and f"{TB_DIR}/{path.name}" not in run_files \
                and "tfevents" in path.name:
            path.unlink(missing_ok=True)
