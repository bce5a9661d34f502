"""Live progress of `offbench eval`: one display in the parent, a row per worker.

Trainers (the parent's own share and each worker) call a *reporter*, a plain callable
taking one event dict: ``{"state": "pretraining" | "training" | "waiting" | "done"}`` or
``{"updates": n, "seeds": k, "last_eval": [...] | None}`` (n updates of a k-seed stack).
A worker's reporter puts ``(row, event)`` on a multiprocessing queue that the parent
drains into the display; the parent's reporter feeds the display directly. The display
draws only on a terminal and never with ``--quiet`` / ``--json``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

Reporter = Callable[[dict[str, Any]], None]


def ignore(event: dict[str, Any]) -> None:
    """The reporter of a run nobody watches."""


class QueueReporter:
    """A worker's reporter: events go to the parent's display through ``queue``."""

    def __init__(self, queue, row: int) -> None:
        self.queue, self.row = queue, row

    def __call__(self, event: dict[str, Any]) -> None:
        self.queue.put(("progress", self.row, event))


class Display:
    """The rows of one `offbench eval`: updates done / total, seed-updates/s, last
    evaluation, ETA; a state column says what a row waits on (start-up, pre-training)."""

    def __init__(self, labels: list[str], totals: list[int], quiet: bool) -> None:
        console = Console(stderr=True)
        self.enabled = not quiet and console.is_terminal
        self._bar = Progress(
            TextColumn("{task.description}"), TextColumn("{task.fields[state]:<11}"),
            BarColumn(bar_width=16), TextColumn("{task.completed:>6.0f}/{task.total:.0f}"),
            TextColumn("{task.fields[rate]:>6} seed-updates/s"),
            TextColumn("eval {task.fields[last_eval]}"), TimeRemainingColumn(),
            console=console, disable=not self.enabled, auto_refresh=self.enabled)
        self._rows = [self._bar.add_task(escape(label), total=max(total, 1), state="starting",
                                         rate="-", last_eval="-")
                      for label, total in zip(labels, totals, strict=True)]
        self._since = [(time.perf_counter(), 0.0) for _ in labels]

    def __enter__(self) -> Display:
        self._bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._bar.__exit__(*exc)

    def reporter(self, row: int) -> Reporter:
        return lambda event: self.handle(row, event)

    def handle(self, row: int, event: dict[str, Any]) -> None:
        task = self._rows[row]
        if "state" in event:
            self._bar.update(task, state=event["state"])
            if event["state"] == "training":  # the rate counts from the first update
                self._since[row] = (time.perf_counter(), self._done(task))
            return
        fields: dict[str, Any] = {"advance": event["updates"] * event["seeds"]}
        if event.get("last_eval"):
            fields["last_eval"] = "/".join(f"{m:.1f}" for m in event["last_eval"])
        self._bar.update(task, **fields)
        t0, done0 = self._since[row]
        elapsed = time.perf_counter() - t0
        if elapsed > 0:
            self._bar.update(task, rate=f"{(self._done(task) - done0) / elapsed:.0f}")

    def _done(self, task) -> float:
        return self._bar.tasks[self._rows.index(task)].completed
