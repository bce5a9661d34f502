"""What the sweep driver needs from a backend (local processes, Ray, ...).

A backend runs cells and reports what happens to them; it decides nothing. The driver
keeps the queue, gives a backend at most ``slots`` cells at a time, retries failures
and writes every result into the runs folder. A backend implements three methods:

    slots: int                          cells that may run at once
    submit(task: Task) -> None          start a cell (called only while a slot is free)
    poll(timeout: float) -> list[Event] what happened since the last poll (waits up to
                                        ``timeout`` seconds for the first event)
    close() -> None                     stop everything it started

Every submitted cell ends in exactly one ``done`` or ``failed`` event, including a cell
whose worker died (a killed process, a lost node): the backend notices and says so.
A worker should call :func:`offbench.sweep.cells.cache_datasets` once at start-up and
run each task with :func:`offbench.sweep.cells.run_cell`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

from offbench.errors import OffbenchError
from offbench.sweep.cells import Result, Task


@dataclasses.dataclass
class Event:
    """``started`` (data: worker id), ``progress`` (data: a run_seeds progress event:
    ``{"updates": n, "seeds": k, ...}`` or ``{"state": ...}``), ``done`` (data: a
    :class:`Result`) or ``failed`` (data: the error, one line)."""

    kind: str
    key: str  # the cell's key
    data: Any = None


class Backend(Protocol):
    slots: int

    def submit(self, task: Task) -> None: ...

    def poll(self, timeout: float) -> list[Event]: ...

    def close(self) -> None: ...


def error_line(exc: BaseException) -> str:
    """A cell's failure as one line: an offbench error's message, else the exception's
    type and message (the traceback stays in the worker)."""
    text = str(exc) if isinstance(exc, OffbenchError) else f"{type(exc).__name__}: {exc}"
    return " ".join(text.split()) or type(exc).__name__


__all__ = ["Backend", "Event", "Result", "Task", "error_line"]
