"""The Ray backend: cells as tasks on long-lived Ray actors, one actor per slot.

``RayBackend(address="auto" | "ray://HOST:PORT")`` joins an existing cluster; without an
address it starts a local Ray instance of ``workers`` CPUs (default: the cores). Each
actor declares one CPU (and one GPU for a cell whose ``device`` is cuda), calls
:func:`offbench.sweep.worker.setup` once, and keeps its imports and loaded datasets
across the cells it runs, as a local worker does. Actors are made on first need, so a
sweep of CPU cells never holds a GPU.

Datasets travel through Ray's object store, not a filesystem: the driver loads each
dataset once (from its store, the catalog's mirror, or Minari: whatever it can see) and
``ray.put``s it; an actor that lacks it fetches it on its first cell of that dataset
(one copy per node in the object store, one per actor in memory, as a local worker).
So a node needs no dataset store, no network access to the mirror, and no copy of a
dataset that exists only on the driver's machine (a user's own or a test's), and the
bytes trained on are the driver's everywhere.

Results come back as task return values (the run files as bytes) and the driver writes
them; the actors write nothing outside their temp folders. Progress reaches the driver
through one small inbox actor (batched, at most twice a second per cell), and so do a
cell's partial run files after a checkpoint (about once a minute). An actor that
dies (SIGKILL, a lost node) fails its cell with "worker died" (the driver retries it)
and is replaced on the next submit. The driver's ``OFFBENCH_*``/``MINARI_*`` variables
go with each task, as the local backend sends them.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import statistics
import time
from typing import Any

import ray

from offbench.data import catalog_entries, load_dataset
from offbench.engine import Event, Task, error_line
from offbench.errors import OffbenchError
from offbench.sweep.cells import Cell, has_dataset, offer_dataset
from offbench.sweep.worker import setup_actor
from offbench.train.seeds import available_cores

_PROGRESS_EVERY_S = 0.5


@ray.remote(num_cpus=0)
class _Inbox:
    """Where actors drop progress events; the driver takes them at each poll."""

    def __init__(self) -> None:
        self.events: list = []

    def add(self, events: list) -> None:
        self.events += events

    def take(self) -> list:
        out, self.events = self.events, []
        return out


class _CellActor:
    """One slot: sets up once, then runs the cells it is given, one at a time."""

    def __init__(self, inbox) -> None:
        self.init_start = time.time()

        setup_actor()
        self.inbox, self.ready_at = inbox, time.time()

    def run(self, serial: int, task: Task, dataset: list, submitted: float) -> tuple:
        """(``done``, Result, timings) or (``failed``, one line, timings) of an engine
        task on a cell (:func:`offbench.sweep.worker.cell_task`). ``dataset`` is
        ``[ObjectRef]``, nested so that Ray fetches it only when this actor lacks it."""
        started = time.time()
        cell = task.args[0].cell
        self.inbox.add.remote([(serial, "started", os.getpid())])
        times = {"submitted": submitted, "started": started, "ready_at": self.ready_at,
                 "init_s": self.ready_at - self.init_start, "ship_s": 0.0}
        progress = _Progress(self.inbox, serial)
        try:
            if not has_dataset(cell.dataset):
                t0 = time.perf_counter()
                # a copy: the object store's arrays are read-only and shared by the node
                offer_dataset(cell.dataset, copy.deepcopy(ray.get(dataset[0])))
                times["ship_s"] = time.perf_counter() - t0
            result = task.fn(*task.args, report=progress)
            progress.flush()
            result.seconds += times["ship_s"]
            result.load_s += times["ship_s"]
            outcome = ("done", result)
        except Exception as exc:  # noqa: BLE001 - every failure goes to the driver
            outcome = ("failed", error_line(exc))
        times["ended"] = time.time()
        return (*outcome, times)


class _Progress:
    """A cell's reporter: seed-updates summed and sent at most every 0.5 s (one small
    actor call), so thousands of cells do not flood the driver."""

    def __init__(self, inbox, serial: int) -> None:
        self.inbox, self.serial, self.done, self.last_eval = inbox, serial, 0, None
        self.sent = time.monotonic()

    def __call__(self, event: dict[str, Any]) -> None:
        if "partial" in event:  # run files after a checkpoint, about once a minute
            self.flush()
            self.inbox.add.remote([(self.serial, "progress", event)])
            return
        if "updates" not in event:
            return  # states ("training", ...) are for `offbench eval`'s own display
        self.done += event["updates"] * event["seeds"]
        self.last_eval = event.get("last_eval") or self.last_eval
        if time.monotonic() - self.sent >= _PROGRESS_EVERY_S:
            self.flush()

    def flush(self) -> None:
        if self.done:
            self.inbox.add.remote([(self.serial, "progress", {
                "updates": self.done, "seeds": 1, "last_eval": self.last_eval})])
            self.done, self.sent = 0, time.monotonic()


@dataclasses.dataclass
class _Slot:
    actor: Any
    gpus: int
    created: float  # driver's wall clock
    serial: int | None = None  # the task it runs
    tasks: int = 0  # finished


@dataclasses.dataclass
class _Running:
    key: Any
    slot: _Slot
    submitted: float


def _gpus(cell: Cell) -> int:
    """A cell asks for a GPU by its device setting (``--set device=cuda``)."""
    return 1 if str(cell.settings.get("device", "cpu")).startswith("cuda") else 0


class RayBackend:
    """Cells on Ray actors; ``address``: ``auto``, ``ray://HOST:PORT``, or None (start a
    local instance of ``workers`` CPUs). ``workers``: cells at once (default: the
    cluster's CPUs)."""

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        self._owns = _connect(address, workers)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.slots = max(1, workers or cpus)
        self._inbox = _Inbox.remote()
        self._actor_class = ray.remote(_CellActor)
        self._slots: list[_Slot] = []
        self._datasets: dict[str, Any] = {}  # id -> ObjectRef
        self._running: dict[Any, _Running] = {}  # result ObjectRef -> its cell
        self._serials: dict[int, Any] = {}  # serial -> result ObjectRef
        self._pending: list[Event] = []  # failures found at submit
        self._serial, self._stillborn = 0, 0
        self.startup_s: list[float] = []
        self._costs: dict[str, list[float]] = {"submit_to_start_s": [], "ship_s": [],
                                               "return_s": [], "put_s": []}

    # ---- submit --------------------------------------------------------------------
    def submit(self, task: Task) -> None:
        key, cell = task.id, task.args[0].cell
        try:
            ref = self._dataset_ref(cell.dataset)
        except Exception as exc:  # noqa: BLE001 - the driver cannot load it: this cell fails
            self._pending.append(Event("failed", key, error_line(exc)))
            return
        slot = self._free_slot(_gpus(cell))
        self._serial += 1
        slot.serial, now = self._serial, time.time()
        result = slot.actor.run.remote(self._serial, task, [ref], now)
        self._running[result] = _Running(key, slot, now)
        self._serials[self._serial] = result

    def _dataset_ref(self, dataset_id: str):
        """The dataset in the object store: loaded and put once per sweep."""
        if dataset_id not in self._datasets:
            t0 = time.perf_counter()
            dataset = load_dataset(dataset_id, download=dataset_id in catalog_entries())
            self._datasets[dataset_id] = ray.put(dataset)
            self._costs["put_s"].append(time.perf_counter() - t0)
        return self._datasets[dataset_id]

    def _free_slot(self, gpus: int) -> _Slot:
        """An idle actor of this shape, else a new one (an idle one of another shape
        makes room: the driver never submits more cells than slots)."""
        idle = [s for s in self._slots if s.serial is None]
        same = next((s for s in idle if s.gpus == gpus), None)
        if same:
            return same
        if len(self._slots) >= self.slots:
            self._retire(idle[0])
        actor = self._actor_class.options(num_cpus=1, num_gpus=gpus, max_restarts=0,
                                          max_task_retries=0).remote(self._inbox)
        slot = _Slot(actor, gpus, time.time())
        self._slots.append(slot)
        return slot

    def _retire(self, slot: _Slot) -> None:
        self._slots.remove(slot)
        ray.kill(slot.actor, no_restart=True)

    # ---- poll ----------------------------------------------------------------------
    def poll(self, timeout: float) -> list[Event]:
        events, self._pending = self._pending, []
        refs = list(self._running)
        ready = []
        if refs:
            ready, _ = ray.wait(refs, num_returns=1, timeout=0 if events else timeout)
            if ready:
                ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
        elif not events:
            time.sleep(min(timeout, 0.05))
        events += self._progress()
        for ref in ready:
            events.append(self._finish(ref))
        return events

    def _progress(self) -> list[Event]:
        try:
            batch = ray.get(self._inbox.take.remote(), timeout=10)
        except ray.exceptions.RayError:
            return []  # progress is for the view only; the results still arrive
        return [Event(kind, self._running[self._serials[serial]].key, data)
                for serial, kind, data in batch if serial in self._serials]

    def _finish(self, ref) -> Event:
        run = self._running.pop(ref)
        received = time.time()
        self._serials.pop(run.slot.serial, None)
        run.slot.serial = None
        try:
            kind, data, times = ray.get(ref)
        except ray.exceptions.RayActorError as exc:
            return self._died(run, exc)
        except ray.exceptions.RayError as exc:  # a lost object or node: retry the cell
            return Event("failed", run.key, error_line(getattr(exc, "cause", None) or exc))
        self._record(run.slot, times, received)
        return Event(kind, run.key, data)

    def _died(self, run: _Running, exc: Exception) -> Event:
        """A dead actor: its cell failed (the driver retries it), its slot is freed for a
        new actor. Actors that die before finishing any cell are a broken set-up."""
        self._slots.remove(run.slot)
        ray.kill(run.slot.actor, no_restart=True)  # an unreachable one must free its CPU
        self._stillborn = 0 if run.slot.tasks else self._stillborn + 1
        why = " ".join(str(exc).split())[:300]
        if self._stillborn >= 3:
            raise OffbenchError(f"Ray actors die before finishing a cell ({why}); check that "
                                "offbench is installed on every node (pip install "
                                "'offbench[ray]') and run one cell with `offbench eval`")
        return Event("failed", run.key, f"worker died (Ray actor: {why})", died=True)

    def _record(self, slot: _Slot, times: dict[str, float], received: float) -> None:
        if slot.tasks == 0:
            self.startup_s.append(times["ready_at"] - slot.created)
        slot.tasks += 1
        self._stillborn = 0
        # a cell waits for its actor's start-up first; that is counted in startup_s
        self._costs["submit_to_start_s"].append(
            times["started"] - max(times["submitted"], times["ready_at"]))
        self._costs["ship_s"].append(times["ship_s"])
        self._costs["return_s"].append(received - times["ended"])

    @property
    def costs(self) -> dict[str, Any]:
        """Per-cell costs outside training, in seconds (medians; put_s and ship_s per
        dataset load), and the cells they are over."""
        c = self._costs
        med = {k: round(statistics.median(v), 5) if v else None for k, v in c.items()}
        return {**med, "cells": len(c["return_s"]), "datasets_put": len(c["put_s"]),
                "put_s_total": round(sum(c["put_s"]), 4),
                "ships": sum(x > 0 for x in c["ship_s"])}

    def close(self) -> None:
        for slot in self._slots:
            ray.kill(slot.actor, no_restart=True)
        ray.kill(self._inbox, no_restart=True)
        self._slots, self._datasets = [], {}
        if self._owns:
            ray.shutdown()


def _connect(address: str | None, workers: int | None) -> bool:
    """Join the cluster at ``address``, or start a local instance; True when this
    backend started Ray (and so shuts it down). A Ray already initialized in this
    process (a test's, a notebook's) is used as it is."""
    if address is not None and address != "auto" and not address.startswith("ray://"):
        raise OffbenchError(f"--address {address!r}: give auto (a cluster started here with "
                            "`ray start`) or ray://HOST:PORT (Ray Client, port 10001)")
    if ray.is_initialized():
        return False

    kwargs: dict[str, Any] = {"log_to_driver": False, "logging_level": "ERROR"}
    if address is None:
        kwargs.update(address="local", num_cpus=workers or available_cores(),
                      include_dashboard=False)
    else:
        kwargs["address"] = address
    try:
        ray.init(**kwargs)
    except (ConnectionError, ray.exceptions.RayError, TimeoutError) as exc:
        raise OffbenchError(_connect_error(address, exc)) from None
    return True


def _connect_error(address: str | None, exc: Exception) -> str:
    where = f"the Ray cluster at {address}" if address else "a local Ray instance"
    if isinstance(exc, getattr(ray.exceptions, "AuthenticationError", ())):
        # Ray >= 2.5x checks its token before it connects, so this is also what an
        # address with no server behind it gets
        return (f"cannot join {where}: Ray refused this client's credentials (token "
                "authentication); check the address, and copy the cluster's token "
                "(`ray get-auth-token` on the head node) to ~/.ray/auth_token")
    first = " ".join(str(exc).split(". ")[0].split())
    return (f"cannot join {where} ({first}); start one with `ray start --head`, or "
            "check --address")


__all__ = ["RayBackend"]
