"""`offbench eval --seeds`: which seeds train together, in which process.

The seeds' updates are shared out evenly over the trainers (the parent itself and
worker processes forked from it, one torch thread each), cutting one seed at a
checkpoint between two of them when an even share needs it (:func:`plan_pieces`).
Within a trainer, pieces with the same start and stop are stacked into one model when
the agent can stack. A seed's numbers do not depend on the plan, so the defaults may
follow the machine's cores. The workers are the execution layer's
(:mod:`offbench.engine`: each share is one task; they die with their parent); the parent
shows one live progress display fed by their events (:mod:`offbench.train.progress`).
"""

from __future__ import annotations

import bisect
import dataclasses
import multiprocessing
import os
import threading
from pathlib import Path
from typing import Any, NamedTuple

import torch

from offbench import data, engine, runs
from offbench.agents import spec
from offbench.errors import InvalidInputError, OffbenchError
from offbench.train import progress
from offbench.train.datasplit import training_rows
from offbench.train.loop import check_trainable, skip_dynamo_import, train_stacked
from offbench.train.precision import check_supported
from offbench.train.protocol import RunProtocol, check_memory
from offbench.train.request import TrainRequest

# Below this many seed-updates a second core saves less than a forked worker's start-up
# (~0.3 s: it inherits the imports and the dataset), so small runs stay in one process.
WORKER_MIN_SEED_UPDATES = 4_000


def available_cores() -> int:
    """CPU cores this process may run on (the affinity mask, not the machine's total)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def plan_workers(num_seeds: int, num_updates: int, can_stack: bool,
                 workers: int | None = None, stack_seeds: bool | None = None,
                 device: str = "cpu") -> tuple[int, bool]:
    """(worker processes, stack seeds within each) for ``offbench eval --seeds``.

    Default: one single-thread worker per core when the budget amortizes a worker's
    start-up, and the seeds of each worker stacked into one model when the agent can.
    On a GPU one process trains every seed: the stack fills the device, and workers are
    forked, which CUDA does not survive once the parent has touched it.
    """
    if stack_seeds is None:
        stack_seeds = can_stack
    if stack_seeds and not can_stack:
        raise InvalidInputError("--stack-seeds on: this agent cannot stack seeds (it sets "
                                "no stackable = True); use --workers instead")
    gpu = not str(device).startswith("cpu")
    if gpu and workers is not None and workers > 1:
        raise InvalidInputError(f"--workers {workers} with device {device}: one process "
                                "trains every seed on a GPU (stacked); drop --workers")
    if workers is None and gpu:
        workers = 1
    if workers is None:
        big = num_seeds * num_updates >= WORKER_MIN_SEED_UPDATES
        workers = min(available_cores(), num_seeds) if big else 1
    if workers < 1:
        raise InvalidInputError(f"--workers must be a positive integer, got {workers}")
    return max(1, min(workers, num_seeds)), stack_seeds


class Piece(NamedTuple):
    """Updates ``start`` to ``stop`` of one seed's run, trained in one go."""

    seed: int
    start: int
    stop: int


def plan_pieces(starts: dict[int, int], num_updates: int, eval_every: int, workers: int
                ) -> list[list[Piece]]:
    """Each worker's pieces, in the order it trains them ("cut the tape").

    ``starts``: each seed's first update (its checkpoint when resuming, else 0). The
    seeds' remaining updates are laid end to end and cut into ``workers`` equal shares,
    each cut moved to the nearest checkpoint (``eval_every`` multiple) or seed boundary,
    so shares differ by at most about one checkpoint interval. A seed cut between two
    workers is a head piece, trained FIRST by its worker, and a tail piece, trained LAST
    by the next worker, which resumes from the head's checkpoint at the cut.
    """
    offsets, pos = {}, 0
    for seed, start in starts.items():
        offsets[seed], pos = pos, pos + num_updates - start
    grid = sorted({pos, *offsets.values(), *(
        offsets[s] + k - st for s, st in starts.items()
        for k in range((st // eval_every + 1) * eval_every, num_updates, eval_every))})
    cuts = [0, *(_nearest(grid, w * pos / workers) for w in range(1, workers)), pos]
    shares = []
    for w in range(workers):
        lo, hi, last = cuts[w], cuts[w + 1], w == workers - 1
        pieces = [Piece(s, st + max(lo, offsets[s]) - offsets[s],
                        st + min(hi, offsets[s] + num_updates - st) - offsets[s])
                  for s, st in starts.items()
                  if _overlaps(lo, hi, offsets[s], num_updates - st, last)]
        shares.append(sorted(pieces, key=lambda p: _order(p, starts, num_updates)))
    return shares


def _nearest(grid: list[int], target: float) -> int:
    i = bisect.bisect_left(grid, target)
    return min(grid[max(i - 1, 0):i + 1], key=lambda g: (abs(g - target), g))


def _overlaps(lo: int, hi: int, offset: int, length: int, last: bool) -> bool:
    if length == 0:  # checkpointed at the end, no summary yet: still to finish somewhere
        return lo <= offset < hi or (last and offset == hi)
    return max(lo, offset) < min(hi, offset + length)


def _order(piece: Piece, starts: dict[int, int], num_updates: int) -> int:
    """Head pieces first (another worker waits on them), tail pieces last."""
    if piece.stop < num_updates:
        return 0
    return 2 if piece.start > starts[piece.seed] else 1


def stack_groups(pieces: list[Piece], stack: bool) -> list[list[Piece]]:
    """Pieces with the same start and stop train as one stack (in plan order)."""
    groups: dict[Any, list[Piece]] = {}
    for piece in pieces:
        groups.setdefault((piece.start, piece.stop) if stack else piece, []).append(piece)
    return list(groups.values())


@dataclasses.dataclass
class _Job:
    """What every trainer of one ``offbench eval`` shares (pickled for spawned workers)."""

    algo: str
    dataset: Any
    config: Any
    protocol: RunProtocol
    out: Any
    stack: bool
    resume: bool
    cuts: dict  # (seed, update) -> Event set once the head piece's checkpoint is there
    loggers: tuple = ()  # logger classes besides the JSONL (offbench.train.loggers)

    def path(self, seed: int) -> Path:
        return runs.run_path(self.out, self.dataset.id, self.algo, seed)


def _run_share(job: _Job, pieces: list[Piece], report, check) -> list[dict[str, Any]]:
    """Train one worker's pieces in order; returns the summaries of the seeds it ends.

    ``check`` raises (or exits) when the share must stop: another trainer failed or the
    parent died. A tail piece waits for its head's checkpoint, checking meanwhile.
    """
    summaries = []
    for group in stack_groups(pieces, job.stack):
        first = group[0]
        continuing = (first.seed, first.start) in job.cuts
        if continuing:
            report({"state": "waiting"})
            for p in group:
                while not job.cuts[(p.seed, p.start)].wait(0.2):
                    check()
        configs = [dataclasses.replace(job.config, seed=p.seed) for p in group]
        results = train_stacked(job.algo, job.dataset, configs, [job.path(p.seed) for p in group],
                                job.protocol, resume=job.resume or continuing, quiet=True,
                                lock=False, stop=first.stop, report=report,
                                continuing=continuing, loggers=job.loggers)
        for p in group:
            if (p.seed, p.stop) in job.cuts:
                job.cuts[(p.seed, p.stop)].set()
        summaries += [{**s, "run_dir": str(job.path(s["seed"]))} for s in results]
    report({"state": "done"})
    return summaries


_JOB: _Job | None = None  # in a worker: the eval it trains for (set once, at start-up)


def _worker_init(job: _Job) -> None:
    """Once per worker, after the engine tied it to its parent: the job (inherited under
    fork, with the cut events), and a stop at the next log point once the parent died."""
    global _JOB
    _JOB = job
    runs.stop_when_orphaned(engine.parent_pid())


def _share_task(pieces: list[Piece], report: progress.Reporter) -> list[dict[str, Any]]:
    return _run_share(_JOB, pieces, report, engine.exit_if_orphaned)


def _failure(event: engine.Event) -> OffbenchError:
    """A worker's failure as the parent raises it (its row is the task id)."""
    if event.died:
        return OffbenchError(f"worker {event.id} stopped (exit code {event.exitcode}) "
                             "before finishing; rerun with --resume")
    if isinstance(event.error, OffbenchError):
        return event.error
    return OffbenchError(f"worker {event.id} failed:\n{event.detail}")


class _Collector:
    """The parent's listener, on a thread: the engine's events into the display, results
    and failures from the workers (a worker that dies without a word is a failure too)."""

    def __init__(self, backend: engine.LocalBackend, shares: list[list[Piece]],
                 display: progress.Display) -> None:
        self.backend, self.display, self.rows = backend, display, len(shares) - 1
        self.runner = engine.Runner(
            backend, lambda row, attempt: engine.Task(row, _share_task, (shares[row],)))
        for row in range(1, len(shares)):
            self.runner.add(row)
        self.runner.submit_ready()  # now: every worker is there to take its share
        self.results: dict[int, list] = {}
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set() and self.error is None and \
                len(self.results) < self.rows:
            for event in self.runner.step(0.2):
                if event.kind == "progress":
                    self.display.handle(event.id, event.data)
                elif event.kind == "done":
                    self.results[event.id] = event.data
                elif event.kind == "failed" and self.error is None:
                    self.error = _failure(event)

    def check(self) -> None:
        if self.error is not None:
            raise self.error

    def wait(self) -> dict[int, list]:
        self._thread.join()
        self.check()
        return self.results

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.backend.close()


def _label(pieces: list[Piece], num_updates: int, starts: dict[int, int]) -> str:
    def one(p: Piece) -> str:
        cut = [f"{p.start}" if p.start > starts[p.seed] else "",
               f"{p.stop}" if p.stop < num_updates else ""]
        return f"{p.seed}[{cut[0]}:{cut[1]}]" if any(cut) else str(p.seed)

    return "seeds " + ",".join(one(p) for p in pieces)


def _train_shares(job: _Job, shares: list[list[Piece]], starts: dict[int, int],
                  quiet: bool, report: progress.Reporter | None = None
                  ) -> list[dict[str, Any]]:
    """The parent trains the first share and workers (the engine's) the others, under
    one display."""

    n = job.protocol.num_updates
    labels = [f"w{i} {_label(sh, n, starts)}" for i, sh in enumerate(shares)]
    totals = [sum(p.stop - p.start for p in sh) for sh in shares]
    if len(shares) == 1 and report is not None:
        return _run_share(job, shares[0], report, lambda: None)
    if len(shares) == 1:
        with progress.Display(labels, totals, quiet) as display:
            return _run_share(job, shares[0], display.reporter(0), lambda: None)
    # fork where it is safe (Linux): a worker inherits the imported modules and the loaded
    # dataset instead of importing and loading them again (~3-5 s each)
    ctx = multiprocessing.get_context(engine.start_method("fork"))
    job = dataclasses.replace(job, cuts={k: ctx.Event() for k in job.cuts})
    _before_fork()
    # before any thread of ours starts (a fork copies only one), and never again after
    backend = engine.LocalBackend(len(shares) - 1, ctx.get_start_method(), init=_worker_init,
                                  init_args=(job,), respawn=False)
    display = progress.Display(labels, totals, quiet)
    collector = _Collector(backend, shares, display)
    try:
        with display:
            collector.start()
            mine = _run_share(job, shares[0], _checked(display.reporter(0), collector),
                              collector.check)
            results = collector.wait()
    finally:
        collector.close()
    return mine + [s for row in sorted(results) for s in results[row]]


def _checked(report: progress.Reporter, collector: _Collector) -> progress.Reporter:
    """The parent's reporter, which also stops its share at the next log point once a
    worker has failed (the files are consistent there)."""
    def checked(event: dict[str, Any]) -> None:
        report(event)
        collector.check()

    return checked


def _before_fork() -> None:
    """A child forked from a parent whose torch ran a parallel op may hang in OpenMP: set
    one thread first. The children inherit the spared torch._dynamo import."""
    torch.set_num_threads(1)
    skip_dynamo_import()


def _standings(job: _Job, seeds: list[int], resume: bool, overwrite: bool
               ) -> tuple[dict[int, int], dict[int, dict]]:
    """(first update of each seed still to train, summaries of complete runs kept).

    Applies --resume / --overwrite here, in the parent, before any worker starts: every
    refusal comes before the first update, and a tail piece never sees a stale file.
    """

    starts, done = {}, {}
    for seed in seeds:
        config, path = dataclasses.replace(job.config, seed=seed), job.path(seed)
        if resume or overwrite:
            with runs.RunGroup(job.algo, [config], [path], job.protocol, job.dataset,
                               resume=resume, overwrite=overwrite, lock=False) as group:
                if group.complete:
                    done[seed] = {**group.summaries()[0], "run_dir": str(path)}
                else:
                    starts[seed] = group.start
        elif runs.standing(job.algo, config, job.protocol, job.dataset, path)[0] == "complete":
            done[seed] = {**runs.read_json(path / runs.SUMMARY), "run_dir": str(path),
                          "already_complete": True}
        else:
            starts[seed] = 0
    return starts, done


def run_seeds(request: TrainRequest, report: progress.Reporter | None = None
              ) -> list[dict[str, Any]]:
    """``offbench eval``: one run per seed of ``request`` (its options checked when it was
    built, :meth:`TrainRequest.build`).

    The rest a user can get wrong (precision on this device, out, dataset, its split,
    memory, a folder in use) is checked here before the first update. Returns each seed's summary
    with ``run_dir``; a plain rerun keeps complete runs (``already_complete``).
    ``report``: progress events of a one-process plan go there instead of a display
    (``offbench sweep`` forwards them from its workers to its own view). Each worker
    writes its own seeds' logs, for every logger of the request.
    """
    protocol, config, out = request.protocol, request.config, request.runs_dir
    check_supported(protocol.precision, getattr(config, "device", "cpu"))
    runs.ensure_writable(out)
    # looked up on the module at each call: a sweep worker caches datasets there
    dataset_id = request.dataset_id
    dataset = data.load_dataset(dataset_id, download=dataset_id in data.catalog_entries())
    check_trainable(dataset, config)
    training_rows(dataset, protocol)  # a split this dataset cannot have: refused here
    seeds, workers, stack_seeds = list(request.seeds), request.workers, request.stack_seeds
    job = _Job(request.algo, dataset, config, protocol, out, False, request.resume, {},
               request.loggers)
    _check_memory(job, len(seeds), workers, stack_seeds)
    with runs.locked([job.path(s) for s in seeds]):
        starts, done = _standings(job, seeds, request.resume, request.overwrite)
        if starts:
            shares = _plan(job, starts, workers, stack_seeds)
            job.cuts = {(p.seed, p.stop): None for sh in shares for p in sh
                        if p.stop < protocol.num_updates}
            done.update({s["seed"]: s for s in _train_shares(job, shares, starts,
                                                             request.quiet, report)})
    return [done[s] for s in seeds]


def _plan(job: _Job, starts: dict[int, int], workers: int | None,
          stack_seeds: bool | None) -> list[list[Piece]]:
    protocol = job.protocol
    n_workers, job.stack = plan_workers(len(starts), protocol.num_updates,
                                        spec(job.algo).stackable, workers, stack_seeds,
                                        getattr(job.config, "device", "cpu"))
    return plan_pieces(starts, protocol.num_updates, protocol.eval_every, n_workers)


def _check_memory(job: _Job, num_seeds: int, workers: int | None,
                  stack_seeds: bool | None) -> None:
    """Before any folder: the largest stack a plan may build is a worker's share of the
    seeds plus a cut seed's piece."""
    dataset = job.dataset
    n_workers, stack = plan_workers(num_seeds, job.protocol.num_updates,
                                    spec(job.algo).stackable, workers, stack_seeds,
                                    getattr(job.config, "device", "cpu"))
    obs_dim = int(dataset.observations.reshape(len(dataset), -1).shape[1])
    check_memory(job.config, obs_dim, dataset.num_actions, len(dataset),
                 min(num_seeds, -(-num_seeds // n_workers) + 1) if stack else 1)
