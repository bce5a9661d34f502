"""The sweep on Ray: the engine's Ray backend (:mod:`offbench.engine.ray`), with each
cell's dataset shipped through Ray's object store and a GPU for a cuda cell.

Datasets travel through the object store, not a filesystem: the driver loads each
dataset once (from its store, the catalog's mirror, or Minari: whatever it can see) and
``ray.put``s it; an actor that lacks it fetches it on its first cell of that dataset
(one copy per node in the object store, one per actor in memory, as a local worker).
So a node needs no dataset store, no network access to the mirror, and no copy of a
dataset that exists only on the driver's machine (a user's own or a test's), and the
bytes trained on are the driver's everywhere.

Results come back as task return values (the run files as bytes) and the driver writes
them; the actors write nothing outside their temp folders. A cell's progress is batched
(at most twice a second) before it goes to the engine's inbox, and so are its partial
run files after a checkpoint (about once a minute). The driver's ``OFFBENCH_*``/
``MINARI_*`` variables go with each task, as with the local backend.
"""

from __future__ import annotations

import copy
import statistics
import time
from typing import Any

import ray

from offbench.data import catalog_entries, load_dataset
from offbench.engine import Task, error_line
from offbench.engine.ray import RayBackend as EngineRayBackend
from offbench.sweep.cells import Result, has_dataset, offer_dataset
from offbench.sweep.cells import Task as CellTask
from offbench.sweep.worker import run_cell_task, setup
from offbench.train.seeds import available_cores

_PROGRESS_EVERY_S = 0.5


def _gpus(task: Task) -> int:
    """A cell asks for a GPU by its device setting (``--set device=cuda``)."""
    device = task.args[0].cell.settings.get("device", "cpu")
    return 1 if str(device).startswith("cuda") else 0


class RayBackend(EngineRayBackend):
    """Cells on Ray actors; ``address``: ``auto``, ``ray://HOST:PORT``, or None (start a
    local instance of ``workers`` CPUs). ``workers``: cells at once (default: the
    cluster's CPUs)."""

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        super().__init__(workers, address, cores=available_cores(), init=setup, gpus=_gpus,
                         startup_error="Ray actors die before finishing a cell ({why}); "
                         "check that offbench is installed on every node (pip install "
                         "'offbench[ray]') and run one cell with `offbench eval`")
        self._datasets: dict[str, Any] = {}  # id -> ObjectRef
        self._put_s: list[float] = []

    def submit(self, task: Task) -> None:
        cell_task, env = task.args
        try:
            ref = self._dataset_ref(cell_task.cell.dataset)
        except Exception as exc:  # noqa: BLE001 - the driver cannot load it: this cell fails
            self.fail(task.id, error_line(exc))
            return
        # nested in a list, so that Ray fetches it only when the actor lacks it
        super().submit(Task(task.id, _run_on_actor, (cell_task, env, [ref])))

    def _dataset_ref(self, dataset_id: str):
        """The dataset in the object store: loaded and put once per sweep."""
        if dataset_id not in self._datasets:
            t0 = time.perf_counter()
            dataset = load_dataset(dataset_id, download=dataset_id in catalog_entries())
            self._datasets[dataset_id] = ray.put(dataset)
            self._put_s.append(time.perf_counter() - t0)
        return self._datasets[dataset_id]

    @property
    def costs(self) -> dict[str, Any]:
        """The engine's per-cell costs, with the object store's: put_s and ship_s per
        dataset load."""
        costs = super().costs
        cells, put = costs.pop("tasks"), self._put_s
        ships = self._costs.get("ship_s", [])
        return {**costs, "put_s": round(statistics.median(put), 5) if put else None,
                "cells": cells, "datasets_put": len(put),
                "put_s_total": round(sum(put), 4), "ships": sum(x > 0 for x in ships)}

    def close(self) -> None:
        super().close()
        self._datasets = {}


def _run_on_actor(cell_task: CellTask, env: dict[str, str], dataset: list, report) -> Result:
    """On an actor: the cell's dataset from the object store if the actor lacks it, then
    the cell, its progress batched."""
    ship_s = 0.0
    if not has_dataset(cell_task.cell.dataset):
        t0 = time.perf_counter()
        # a copy: the object store's arrays are read-only and shared by the node
        offer_dataset(cell_task.cell.dataset, copy.deepcopy(ray.get(dataset[0])))
        ship_s = time.perf_counter() - t0
    report.cost("ship_s", ship_s)
    progress = _Progress(report)
    result = run_cell_task(cell_task, env, progress)
    progress.flush()
    result.seconds += ship_s
    result.load_s += ship_s
    return result


class _Progress:
    """A cell's reporter: seed-updates summed and sent at most every 0.5 s (one small
    actor call), so thousands of cells do not flood the driver."""

    def __init__(self, report) -> None:
        self.report, self.done, self.last_eval = report, 0, None
        self.sent = time.monotonic()

    def __call__(self, event: dict[str, Any]) -> None:
        if "partial" in event:  # run files after a checkpoint, about once a minute
            self.flush()
            self.report(event)
            return
        if "updates" not in event:
            return  # states ("training", ...) are for `offbench eval`'s own display
        self.done += event["updates"] * event["seeds"]
        self.last_eval = event.get("last_eval") or self.last_eval
        if time.monotonic() - self.sent >= _PROGRESS_EVERY_S:
            self.flush()

    def flush(self) -> None:
        if self.done:
            self.report({"updates": self.done, "seeds": 1, "last_eval": self.last_eval})
            self.done, self.sent = 0, time.monotonic()


__all__ = ["RayBackend"]
