"""The sweep driver: which cells still have work, handing them to a backend, retries,
writing results back (the plan a ``--dry-run`` prints and its estimate: :mod:`costs`).

Only the driver touches the runs folder. A cell whose runs are all complete is skipped;
one with checkpoints is resumed from them (the files are shipped with the task); a cell
that fails (an error, a dead worker) is queued again until it has had ``1 + retries``
attempts, and never stops the others. A running cell's partial run files (sent after a
checkpoint, about once a minute) are written as incomplete runs and shipped with a retry,
so neither a dead worker nor a killed driver costs more than that minute.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from offbench.engine import Backend, Event, Runner
from offbench.sweep.cells import Cell, Task, standing, write_back
from offbench.sweep.worker import cell_task
from offbench.train.protocol import resolve_options


@dataclasses.dataclass
class CellState:
    """One cell's life in a sweep (what the live view and the report show)."""

    cell: Cell
    status: str = "queued"  # queued | running | done | failed | complete (kept as it was)
    attempts: int = 0
    error: str | None = None
    seconds: float = 0.0  # in the worker, over every attempt
    load_s: float = 0.0
    write_s: float = 0.0
    train_s: float = 0.0  # of ``seconds``, training and evaluating (the summaries' wall)
    done_updates: int = 0  # seed-updates of the current attempt so far
    partials: int = 0  # partial run files written while it ran
    ship: dict = dataclasses.field(default_factory=dict)

    @property
    def seed_updates(self) -> int:
        return self.cell.num_updates * len(self.cell.seeds)

    def row(self) -> dict[str, Any]:
        c = self.cell
        return {"key": c.key, "algo": c.algo, "dataset": c.dataset, "seeds": list(c.seeds),
                "grid": c.grid or None, "status": self.status, "attempts": self.attempts,
                "error": self.error, "seconds": round(self.seconds, 3),
                "load_s": round(self.load_s, 3), "write_s": round(self.write_s, 4),
                "train_s": round(self.train_s, 3), "partials": self.partials,
                "seed_updates": self.seed_updates if self.status != "complete" else 0}


def plan(cells: list[Cell], runs: str | Path) -> list[CellState]:
    """Each cell narrowed to the seeds still to train (complete ones are kept)."""
    check_cell_options(cells)
    states = []
    for cell in cells:
        todo, ship = standing(cell, runs)
        if not todo:
            states.append(CellState(cell, status="complete"))
        else:
            narrowed = dataclasses.replace(cell, seeds=tuple(todo))
            states.append(CellState(narrowed, ship=ship))
    return states


def check_cell_options(cells: list[Cell]) -> None:
    """Every cell's options read as its worker will read them, before any cell starts:
    a bad value (``--set hidden=``, a seed, an out-of-bounds budget) is one line now,
    not a cell failing its retries in a worker."""
    seen = set()
    for cell in cells:
        key = (cell.algo, repr(sorted(cell.settings.items())))
        if key not in seen:
            seen.add(key)
            resolve_options(cell.algo, cell.settings)


def run_plan(states: list[CellState], runs: str | Path, make_backend: Callable[[], Backend],
             retries: int = 2, on_change: Callable[[list[CellState]], None] | None = None,
             logger: str | None = None) -> dict[str, Any]:
    """Run every queued cell to done or failed; returns the report (see :func:`report`).
    ``logger``: each cell's loggers besides the JSONL (``run_seeds(logger=)``). The
    engine's runner submits the cells and retries them; each attempt's task is built
    when it starts, so a retry ships the partial run files of the attempts before it."""
    started = time.perf_counter()
    by_key = {s.cell.key: s for s in states}
    todo = [s.cell.key for s in states if s.status == "queued"]
    backend = make_backend() if todo else None
    try:
        if backend is not None:
            _run(Runner(backend, lambda key, attempt: cell_task(Task(
                by_key[key].cell, by_key[key].ship, attempt, logger)), retries),
                todo, by_key, runs, states, on_change)
    finally:
        startup = list(getattr(backend, "startup_s", []) or [])
        costs = getattr(backend, "costs", None)  # a backend's own per-cell costs, if it has
        if backend is not None:
            backend.close()
    result = report(states, runs, time.perf_counter() - started, startup)
    if costs:
        result["backend_costs"] = costs
    return result


def _run(runner: Runner, todo: list[str], by_key: dict[str, CellState], runs: str | Path,
         states: list[CellState], on_change: Callable[[list[CellState]], None] | None) -> None:
    for key in todo:
        runner.add(key)
    while runner.busy:
        for event in runner.step(0.5):
            _handle(event, by_key, runs)
        if on_change:
            on_change(states)


def _handle(event: Event, by_key: dict[str, CellState], runs: str | Path) -> None:
    state = by_key.get(event.id)
    if state is None:
        return
    if event.kind == "submitted":
        state.status, state.attempts, state.done_updates = "running", event.data, 0
    elif event.kind == "progress" and "updates" in event.data:
        state.done_updates += event.data["updates"] * event.data["seeds"]
    elif event.kind == "progress" and "partial" in event.data:
        # only the running attempt's: a late one (Ray's inbox) must not undo a result
        if state.status == "running" and event.data["attempt"] == state.attempts:
            t0 = time.perf_counter()
            write_back(state.cell, runs, event.data["partial"])  # no summary: incomplete
            state.write_s += time.perf_counter() - t0
            state.ship.update(event.data["partial"])  # a retry resumes from here
            state.partials += 1
    elif event.kind == "done":
        t0 = time.perf_counter()
        write_back(state.cell, runs, event.data.files)
        state.write_s += time.perf_counter() - t0
        state.seconds += event.data.seconds
        state.load_s += event.data.load_s
        state.train_s += max((s.get("wall_time_s") or 0.0
                              for s in event.data.summaries), default=0.0)
        state.status, state.error, state.done_updates = "done", None, state.seed_updates
    elif event.kind == "failed":
        state.error = str(event.data)
        state.status = "failed" if event.final else "queued"


def report(states: list[CellState], runs: str | Path, wall_s: float,
           startup_s: list[float] | None = None) -> dict[str, Any]:
    """The sweep's JSON report: counts, each cell's row, throughput."""
    counts = {k: sum(s.status == k for s in states)
              for k in ("complete", "done", "failed", "queued", "running")}
    trained = sum(s.seed_updates for s in states if s.status == "done")
    return {"runs": str(runs), "cells": [s.row() for s in states], "counts": counts,
            "seed_updates": trained, "wall_s": round(wall_s, 3),
            "seed_updates_per_s": round(trained / wall_s, 1) if wall_s > 0 and trained else None,
            "worker_startup_s": [round(x, 3) for x in startup_s or []],
            "nothing_to_do": counts["complete"] == len(states)}
