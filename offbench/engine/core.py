"""Tasks, events, the backend protocol and the runner that queues and retries tasks.

A backend runs tasks and reports what happens to them; it decides nothing:

    slots: int                          tasks that may run at once
    submit(task: Task) -> None          start a task (called only while a slot is free)
    poll(timeout: float) -> list[Event] what happened since the last poll (waits up to
                                        ``timeout`` seconds for the first event)
    close() -> None                     stop everything it started

Every submitted task ends in exactly one ``done`` or ``failed`` event, including a task
whose worker died (a killed process, a lost node): the backend notices and says so.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable, Hashable
from typing import Any, Protocol

from offbench.errors import OffbenchError


@dataclasses.dataclass(frozen=True)
class Task:
    """``fn(*args, report=report)`` in a worker; ``report(data)`` sends a ``progress``
    event to the parent. ``fn`` must be importable by name (it is pickled)."""

    id: Hashable
    fn: Callable[..., Any]
    args: tuple = ()


@dataclasses.dataclass
class Event:
    """``submitted`` (by the runner; data: the attempt), ``started`` (data: the worker
    id), ``progress`` (data: what the task reported), ``done`` (data: the task's return
    value) or ``failed`` (data: the error, one line). A failed event also carries
    ``error`` (the exception when it pickles, else None), ``detail`` (the traceback),
    ``died`` and ``exitcode`` (its worker died), and ``final`` (set by the runner: no
    retry is left)."""

    kind: str
    id: Hashable
    data: Any = None
    error: BaseException | None = None
    detail: str = ""
    died: bool = False
    exitcode: int | None = None
    final: bool = True


def error_line(exc: BaseException) -> str:
    """A failure as one line: an offbench error's message, else the exception's type and
    message (the traceback stays in ``Event.detail``)."""
    text = str(exc) if isinstance(exc, OffbenchError) else f"{type(exc).__name__}: {exc}"
    return " ".join(text.split()) or type(exc).__name__


def exit_text(code: int | None) -> str:
    """A dead process's exit status as words: ``signal 9`` or ``exit code 1``."""
    return f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"


class Backend(Protocol):
    slots: int

    def submit(self, task: Task) -> None: ...

    def poll(self, timeout: float) -> list[Event]: ...

    def close(self) -> None: ...


class Runner:
    """Queued task ids onto a backend, at most ``backend.slots`` at once; a failed task
    is queued again (last, so the others go first) until it has had ``1 + retries``
    attempts. ``make(id, attempt)`` builds each attempt's task when it is submitted, so
    a retry can carry what the earlier attempt left (a checkpoint, say)."""

    def __init__(self, backend: Backend, make: Callable[[Hashable, int], Task],
                 retries: int = 0) -> None:
        self.backend, self.make, self.retries = backend, make, retries
        self.queue: deque = deque()
        self.running: set = set()
        self.attempts: dict[Hashable, int] = {}

    def add(self, task_id: Hashable) -> None:
        self.queue.append(task_id)

    @property
    def busy(self) -> bool:
        return bool(self.queue or self.running)

    def submit_ready(self) -> list[Event]:
        """Submit the queued tasks that fit; their ``submitted`` events."""
        events = []
        while self.queue and len(self.running) < self.backend.slots:
            task_id = self.queue.popleft()
            attempt = self.attempts[task_id] = self.attempts.get(task_id, 0) + 1
            events.append(Event("submitted", task_id, attempt))
            self.backend.submit(self.make(task_id, attempt))
            self.running.add(task_id)
        return events

    def step(self, timeout: float) -> list[Event]:
        """Submit what fits, then the backend's events (retries queued, ``final`` set)."""
        events = self.submit_ready()
        for event in self.backend.poll(timeout):
            if event.kind in ("done", "failed"):
                self.running.discard(event.id)
            if event.kind == "failed":
                event.final = self.attempts.get(event.id, 0) > self.retries
                if not event.final:
                    self.queue.append(event.id)
            events.append(event)
        return events
