"""The Ray backend: tasks on long-lived Ray actors, one actor per slot.

``RayBackend(address="auto" | "ray://HOST:PORT")`` joins an existing cluster; without an
address it starts a local Ray instance of ``workers`` CPUs (default: the cores). Each
actor declares one CPU (and the GPUs ``gpus(task)`` asks for), runs the caller's
``init`` once (after :func:`offbench.engine.process.start_worker`), and keeps what it
loaded across the tasks it runs, as a local worker does. Actors are made on first need,
so tasks that need no GPU never hold one.

Results come back as task return values. Progress reaches the parent through one small
inbox actor, read at each poll. An actor that dies (SIGKILL, a lost node) fails its task
with ``died`` set (the runner retries it) and its slot gets a new actor on the next
submit. A task may record named costs (``report.cost(name, seconds)``); :attr:`costs`
gives their medians with the backend's own (submit to start, return).

Optional: ``pip install 'offbench[ray]'``; import this module only when asked for Ray.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time
import traceback
from collections.abc import Callable
from typing import Any

import ray

from offbench.engine.core import Event, Task, error_line
from offbench.engine.process import start_worker
from offbench.errors import OffbenchError


@ray.remote(num_cpus=0)
class _Inbox:
    """Where actors drop progress events; the parent takes them at each poll."""

    def __init__(self) -> None:
        self.events: list = []

    def add(self, events: list) -> None:
        self.events += events

    def take(self) -> list:
        out, self.events = self.events, []
        return out


class _Reporter:
    """A task's ``report`` on an actor: progress through the inbox, costs kept here."""

    def __init__(self, inbox, serial: int) -> None:
        self.inbox, self.serial, self.costs = inbox, serial, {}

    def __call__(self, data: Any) -> None:
        self.inbox.add.remote([(self.serial, "progress", data)])

    def cost(self, name: str, seconds: float) -> None:
        self.costs[name] = self.costs.get(name, 0.0) + seconds


class _TaskActor:
    """One slot: sets up once, then runs the tasks it is given, one at a time."""

    def __init__(self, inbox, init: Callable | None) -> None:
        self.init_start = time.time()
        start_worker(os.getppid(), forked=False, threads=1)
        if init is not None:
            init()
        self.inbox, self.ready_at = inbox, time.time()

    def run(self, serial: int, task: Task, submitted: float) -> tuple:
        """(``done``, result, timings) or (``failed``, (one line, traceback), timings)."""
        started = time.time()
        self.inbox.add.remote([(serial, "started", os.getpid())])
        report = _Reporter(self.inbox, serial)
        try:
            outcome = ("done", task.fn(*task.args, report=report))
        except Exception as exc:  # noqa: BLE001 - every failure goes to the parent
            outcome = ("failed", (error_line(exc), traceback.format_exc()))
        times = {"submitted": submitted, "started": started, "ready_at": self.ready_at,
                 "ended": time.time(), "costs": report.costs}
        return (*outcome, times)


@dataclasses.dataclass
class _Slot:
    actor: Any
    gpus: int
    created: float  # parent's wall clock
    serial: int | None = None  # the task it runs
    tasks: int = 0  # finished


@dataclasses.dataclass
class _Running:
    id: Any
    slot: _Slot


class RayBackend:
    """Tasks on Ray actors; ``address``: ``auto``, ``ray://HOST:PORT``, or None (start a
    local instance of ``workers`` CPUs). ``workers``: tasks at once (default: the
    cluster's CPUs). ``startup_error`` (with ``{why}``) is raised when three actors in a
    row die before finishing a task."""

    def __init__(self, workers: int | None = None, address: str | None = None, *,
                 cores: int = 1, init: Callable | None = None,
                 gpus: Callable[[Task], int] = lambda task: 0,
                 startup_error: str = "Ray actors die before finishing a task ({why})") -> None:
        self._owns = connect(address, workers or cores)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.slots = max(1, workers or cpus)
        self._init, self._gpus, self._startup_error = init, gpus, startup_error
        self._inbox = _Inbox.remote()
        self._actor_class = ray.remote(_TaskActor)
        self._slots: list[_Slot] = []
        self._running: dict[Any, _Running] = {}  # result ObjectRef -> its task
        self._serials: dict[int, Any] = {}  # serial -> result ObjectRef
        self._pending: list[Event] = []  # failures found at submit
        self._serial, self._stillborn = 0, 0
        self.startup_s: list[float] = []
        self._costs: dict[str, list[float]] = {"submit_to_start_s": [], "return_s": []}

    # ---- submit --------------------------------------------------------------------
    def submit(self, task: Task) -> None:
        slot = self._free_slot(self._gpus(task))
        self._serial += 1
        slot.serial = self._serial
        result = slot.actor.run.remote(self._serial, task, time.time())
        self._running[result] = _Running(task.id, slot)
        self._serials[self._serial] = result

    def fail(self, task_id: Any, line: str) -> None:
        """Fail a task at submit (the parent cannot prepare it): reported at the next poll."""
        self._pending.append(Event("failed", task_id, line))

    def _free_slot(self, gpus: int) -> _Slot:
        """An idle actor of this shape, else a new one (an idle one of another shape
        makes room: the runner never submits more tasks than slots)."""
        idle = [s for s in self._slots if s.serial is None]
        same = next((s for s in idle if s.gpus == gpus), None)
        if same:
            return same
        if len(self._slots) >= self.slots:
            self._retire(idle[0])
        actor = self._actor_class.options(num_cpus=1, num_gpus=gpus, max_restarts=0,
                                          max_task_retries=0).remote(self._inbox, self._init)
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
            return []  # progress is for display only; the results still arrive
        return [Event(kind, self._running[self._serials[serial]].id, data)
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
        except ray.exceptions.RayError as exc:  # a lost object or node: retry the task
            return Event("failed", run.id, error_line(getattr(exc, "cause", None) or exc))
        self._record(run.slot, times, received)
        if kind == "failed":
            return Event("failed", run.id, data[0], detail=data[1])
        return Event(kind, run.id, data)

    def _died(self, run: _Running, exc: Exception) -> Event:
        """A dead actor: its task failed (the runner retries it), its slot is freed for
        a new actor. Actors that die before finishing any task are a broken set-up."""
        self._slots.remove(run.slot)
        ray.kill(run.slot.actor, no_restart=True)  # an unreachable one must free its CPU
        self._stillborn = 0 if run.slot.tasks else self._stillborn + 1
        why = " ".join(str(exc).split())[:300]
        if self._stillborn >= 3:
            raise OffbenchError(self._startup_error.format(why=why))
        return Event("failed", run.id, f"worker died (Ray actor: {why})", died=True)

    def _record(self, slot: _Slot, times: dict[str, Any], received: float) -> None:
        if slot.tasks == 0:
            self.startup_s.append(times["ready_at"] - slot.created)
        slot.tasks += 1
        self._stillborn = 0
        # a task waits for its actor's start-up first; that is counted in startup_s
        self._costs["submit_to_start_s"].append(
            times["started"] - max(times["submitted"], times["ready_at"]))
        self._costs["return_s"].append(received - times["ended"])
        for name, seconds in times["costs"].items():
            self._costs.setdefault(name, []).append(seconds)

    @property
    def costs(self) -> dict[str, Any]:
        """Per-task costs outside the task's own work, in seconds (medians), and the
        number of tasks they are over."""
        c = self._costs
        med = {k: round(statistics.median(v), 5) if v else None for k, v in c.items()}
        return {**med, "tasks": len(c["return_s"])}

    def close(self) -> None:
        for slot in self._slots:
            ray.kill(slot.actor, no_restart=True)
        ray.kill(self._inbox, no_restart=True)
        self._slots = []
        if self._owns:
            ray.shutdown()


def connect(address: str | None, cpus: int) -> bool:
    """Join the cluster at ``address``, or start a local instance of ``cpus`` CPUs; True
    when this call started Ray (and so the backend shuts it down). A Ray already
    initialized in this process (a test's, a notebook's) is used as it is."""
    if address is not None and address != "auto" and not address.startswith("ray://"):
        raise OffbenchError(f"--address {address!r}: give auto (a cluster started here with "
                            "`ray start`) or ray://HOST:PORT (Ray Client, port 10001)")
    if ray.is_initialized():
        return False

    kwargs: dict[str, Any] = {"log_to_driver": False, "logging_level": "ERROR"}
    if address is None:
        kwargs.update(address="local", num_cpus=cpus, include_dashboard=False)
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


__all__ = ["RayBackend", "connect"]
