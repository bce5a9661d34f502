"""Cells: one algorithm x dataset x seed group (x grid point), and how one runs anywhere.

A cell runs in a private temp folder on whatever machine a backend picks: the driver
ships it the cell's partial run files (to resume), the cell trains through
``run_seeds`` (its seeds stacked, one process) and returns its run files as bytes. Only
the driver writes the runs folder (:func:`write_back`, atomic, summary last), so workers
need no shared filesystem and a killed worker leaves nothing half-written.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import offbench.data
from offbench.errors import BadProtocolError
from offbench.runs import (
    CHECKPOINT,
    CONFIG,
    EVALS,
    METRICS,
    RUN_FILES,
    SUMMARY,
    RunFiles,
    can_resume,
    damage,
    has_file,
    protocol_difference,
    read_run_files,
    run_path,
    write_run_files,
)
from offbench.train import RunProtocol, TrainRequest, run_seeds

# A test hook (never set in use): "kill:<cell key>:<marker file>" makes the worker running
# that cell SIGKILL itself at its first progress report, once (the marker remembers),
# "kill-after-partial:..." once it has sent its first partial run files;
# "fail:<dataset id>" makes loading that dataset fail in every attempt.
FAULT_ENV = "OFFBENCH_SWEEP_FAULT"
# A running cell sends the driver its run files after a checkpoint, at most this often; the
# driver writes them as incomplete runs, so an interrupted sweep (a killed driver or worker)
# resumes from there and loses at most this much of each running cell. PARTIAL_ENV
# overrides it (tests: 0, every checkpoint).
PARTIAL_EVERY_S = 60.0
PARTIAL_ENV = "OFFBENCH_SWEEP_PARTIAL_S"
SCRATCH_PREFIX = "offbench-cell-"  # + the worker's pid: a dead worker's folder is found
SCRATCH_MIN_FREE = 1 << 30  # bytes free in /dev/shm for cells to train there
SHM = Path("/dev/shm")


@dataclasses.dataclass(frozen=True)
class Cell:
    """What to train: everything a worker needs, and nothing machine-specific."""

    algo: str
    dataset: str
    seeds: tuple[int, ...]
    settings: dict[str, Any]  # run protocol keys and agent options, one grid point
    grid: str = ""  # the grid point's label, e.g. "alpha=0.5" ('' without a grid)

    @property
    def key(self) -> str:
        return " ".join(p for p in (self.grid, self.algo, self.dataset,
                                    "seeds " + seed_text(self.seeds)) if p)

    @property
    def num_updates(self) -> int:
        return RunProtocol.from_overrides(self.settings)[0].num_updates

    def root(self, runs: str | Path) -> Path:
        """The runs folder this cell's runs go in. A grid point has its own beside it,
        ``<runs>@alpha=0.5``: a complete runs folder, so ``offbench leaderboard build
        --runs`` reads one point, and the main folder's tables never mix points."""
        runs = Path(runs)
        return runs.parent / f"{runs.name}@{self.grid}" if self.grid else runs

    def path(self, runs: str | Path, seed: int) -> Path:
        return run_path(self.root(runs), self.dataset, self.algo, seed)


def seed_text(seeds) -> str:
    """(0, 1, 2, 4) -> '0-2,4': the ``--seeds`` spelling."""
    parts, run = [], []
    for s in seeds:
        if run and s != run[-1] + 1:
            parts.append(run)
            run = []
        run.append(s)
    parts += [run] if run else []
    return ",".join(f"{r[0]}-{r[-1]}" if len(r) > 1 else str(r[0]) for r in parts)


@dataclasses.dataclass
class Task:
    """A cell to run, with the partial run files of the seeds it resumes."""

    cell: Cell
    files: dict[int, RunFiles]
    attempt: int = 1
    logger: str | None = None  # run_seeds(logger=): e.g. "tensorboard" (changes no number)


@dataclasses.dataclass
class Result:
    """What a finished cell returns to the driver."""

    files: dict[int, RunFiles]
    summaries: list[dict[str, Any]]
    seconds: float  # the whole cell in the worker
    load_s: float  # of which loading the dataset (0 when the worker had it cached)


def run_cell(task: Task, report: Callable[[dict[str, Any]], None] | None = None) -> Result:
    """Train one cell in a private temp folder; return its run files (worker side)."""
    cell, started, loaded = task.cell, time.perf_counter(), _LOAD_S[0]
    with tempfile.TemporaryDirectory(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-",
                                     dir=_scratch_root()) as scratch:
        tmp = Path(scratch) / "runs"  # a grid point's root is a sibling: inside scratch
        for seed, files in task.files.items():
            _unpack(cell.path(tmp, seed), files)
        reporter = _snapshots(task, tmp, _faulty(cell, report))
        request = TrainRequest.build(cell.algo, cell.dataset, cell.seeds, cell.root(tmp),
                                     dict(cell.settings), resume=True, quiet=True, workers=1,
                                     logger=task.logger)
        summaries = run_seeds(request, report=reporter)
        files = {seed: _pack(cell.path(tmp, seed)) for seed in cell.seeds}
    for s in summaries:
        s.pop("run_dir", None)  # a temp path, gone now
    return Result(files, summaries, time.perf_counter() - started, _LOAD_S[0] - loaded)


def clear_stale_scratch(*roots: str | Path) -> None:
    """Remove the scratch folders of workers that are gone: a SIGKILL skips their cleanup,
    and in /dev/shm they would hold memory until a reboot. A folder whose process is
    alive (or whose pid was reused) is left alone. A worker calls it once, at its start:
    a dead worker's replacement (or the next sweep's workers) then clear its folder."""
    for root in roots or (SHM, tempfile.gettempdir()):
        for path in Path(root).glob(f"{SCRATCH_PREFIX}*-*"):
            pid = path.name[len(SCRATCH_PREFIX):].split("-", 1)[0]
            if pid.isdigit() and not _alive(int(pid)):
                shutil.rmtree(path, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's process
    return True


def _scratch_root(shm: Path = SHM) -> str | None:
    """Memory-backed /dev/shm where there is one with room: the run group fsyncs every file
    it writes, which costs tens of ms per cell on a disk and buys nothing in a scratch
    folder the driver copies from (it writes durably itself). A container's default
    /dev/shm (64 MiB) is too small for a few cells' checkpoints: then the temp folder."""
    if not (shm.is_dir() and os.access(shm, os.W_OK)):
        return None
    return str(shm) if shutil.disk_usage(shm).free >= SCRATCH_MIN_FREE else None


def _unpack(run_dir: Path, files: RunFiles) -> None:
    for name, data in files.items():
        (run_dir / name).parent.mkdir(parents=True, exist_ok=True)
        (run_dir / name).write_bytes(data)


def _snapshots(task: Task, tmp: Path, report: Callable[[dict[str, Any]], None]
               ) -> Callable[[dict[str, Any]], None]:
    """The cell's reporter, which also reports ``{"partial": {seed: run files}, "attempt"}``
    right after a checkpoint (an event with ``last_eval``), at most every PARTIAL_EVERY_S."""
    every = float(os.environ.get(PARTIAL_ENV, PARTIAL_EVERY_S))
    cell, last = task.cell, [time.monotonic()]

    def reporter(event: dict[str, Any]) -> None:
        report(event)
        if event.get("last_eval") is not None and time.monotonic() - last[0] >= every:
            files = {seed: _pack(cell.path(tmp, seed), partial=True) for seed in cell.seeds}
            report({"partial": files, "attempt": task.attempt})
            last[0] = time.monotonic()

    return reporter


def _pack(run_dir: Path, partial: bool = False) -> RunFiles:
    """The run files (``partial``: all but the summary), and the TensorBoard logger's event
    file (``tb/``) when it wrote one: the driver writes it back beside the JSONL it copies."""
    names = tuple(n for n in RUN_FILES if not (partial and n == SUMMARY))
    return read_run_files(run_dir, names, logs=True)


# ---- a worker's dataset cache --------------------------------------------------------

_DATASETS: dict[str, Any] = {}
_LOAD_S = [0.0]  # seconds this process spent loading datasets (for a cell's load_s)


def cache_datasets() -> None:
    """In a worker process: load each dataset once, not once per cell.

    ``run_seeds`` looks ``load_dataset`` up on ``offbench.data`` at each call, so the
    worker swaps in a caching loader there (in its own process only). A dataset is
    read-only once loaded, so cells can share it.
    """
    load = getattr(offbench.data.load_dataset, "__wrapped__", offbench.data.load_dataset)

    def cached(dataset_id: str, download: bool = True, remote: str | None = None):
        _fault_on_load(dataset_id)
        key = _cache_key(dataset_id, remote)
        if key not in _DATASETS:
            t0 = time.perf_counter()
            _DATASETS[key] = load(dataset_id, download=download, remote=remote)
            _LOAD_S[0] += time.perf_counter() - t0
        return _DATASETS[key]

    cached.__wrapped__ = load
    offbench.data.load_dataset = cached


def _cache_key(dataset_id: str, remote: str | None = None) -> tuple:
    # the same id in another store (home, Minari folder, mirror) is another dataset
    return (dataset_id, remote, os.environ.get("OFFBENCH_HOME"),
            os.environ.get("MINARI_DATASETS_PATH"))


def has_dataset(dataset_id: str) -> bool:
    """Whether this worker's cache holds ``dataset_id`` (for the current store)."""
    return _cache_key(dataset_id) in _DATASETS


def offer_dataset(dataset_id: str, dataset: Any) -> None:
    """Put a dataset loaded elsewhere (the Ray driver's, shipped through the object store)
    in this worker's cache, as if this worker had loaded it from its own store."""
    _DATASETS[_cache_key(dataset_id)] = dataset


def _fault_on_load(dataset_id: str) -> None:
    fault = os.environ.get(FAULT_ENV, "")
    if fault.startswith("fail:") and fault[5:] == dataset_id:
        raise OSError(f"test fault: cannot load {dataset_id}")


def _faulty(cell: Cell, report):
    """The cell's reporter, which kills this worker once for the kill test hooks: at its
    first progress report ("kill:"), or once it has sent a partial ("kill-after-partial:")."""
    kind, _, rest = os.environ.get(FAULT_ENV, "").partition(":")
    if kind not in ("kill", "kill-after-partial"):
        return report or (lambda event: None)
    key, _, marker = rest.rpartition(":")
    trigger = "updates" if kind == "kill" else "partial"

    def reporter(event: dict[str, Any]) -> None:
        if report:
            report(event)
        if key == cell.key and event.get(trigger) and not Path(marker).exists():
            Path(marker).write_text("killed once\n")
            os.kill(os.getpid(), signal.SIGKILL)

    return reporter


# ---- the driver's side: where each seed stands, and writing results back -------------

def standing(cell: Cell, runs: str | Path) -> tuple[list[int], dict[int, RunFiles]]:
    """(seeds still to train, partial run files to ship for those that can resume).

    A complete run (with its summary) is kept, but only of the same protocol: one of another
    budget is refused, never silently mixed in. A run with a checkpoint resumes from it;
    one without starts again (its few log lines are replaced on write-back).
    """
    protocol = RunProtocol.from_overrides(cell.settings)[0]
    todo, ship = [], {}
    for seed in cell.seeds:
        run_dir = cell.path(runs, seed)
        if has_file(run_dir, SUMMARY):  # in its folder or its dataset's archive
            if damage(run_dir) is not None:
                continue  # kept as it is, never trained over: the tables list it as excluded
            differ = protocol_difference(run_dir, protocol)
            if differ:
                k, have, want = differ
                raise BadProtocolError(
                    f"run {run_dir} has {k} = {have}, the protocol asks for "
                    f"{want}; delete it or point the protocol's runs at "
                    "another folder")
            continue
        todo.append(seed)
        if can_resume(run_dir):
            ship[seed] = read_run_files(run_dir, (CONFIG, METRICS, EVALS, CHECKPOINT))
    return todo, ship


def write_back(cell: Cell, runs: str | Path, files: dict[int, RunFiles]) -> None:
    """Write a cell's returned run files into the runs folder: each file atomically, the
    summary last (a run without it is incomplete), under the folders' locks."""
    write_run_files({seed: cell.path(runs, seed) for seed in files}, files)
