"""Live progress of `offbench eval`: one display in the parent, a row per worker.

Trainers (the parent's own share and each worker) call a *reporter*, a plain callable
taking one event dict: ``{"state": "pretraining" | "training" | "waiting" | "done"}`` or
``{"updates": n, "seeds": k, "last_eval": [...] | None}`` (n updates of a k-seed stack).
A worker's reporter puts ``(row, event)`` on a multiprocessing queue that the parent
drains into the display; the parent's reporter feeds the display directly. The display
draws bars only on a terminal and never with ``--quiet`` / ``--json``. Without a terminal
(a log file, CI, ``nohup``) it prints a plain line every ``PLAIN_EVERY_S`` instead, so a
long run is never silent.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.text import Text

Reporter = Callable[[dict[str, Any]], None]
# Under a minute, so a log shows the run alive at least once a minute.
PLAIN_EVERY_S = 30.0


def ignore(event: dict[str, Any]) -> None:
    """The reporter of a run nobody watches."""


class Display:
    """The rows of one `offbench eval`: updates done / total, seed-updates/s, last
    evaluation, ETA; a state column says what a row waits on (start-up, pre-training)."""

    def __init__(self, labels: list[str], totals: list[int], quiet: bool,
                 plain_every: float = PLAIN_EVERY_S) -> None:
        console = Console(stderr=True)
        self.enabled = not quiet and console.is_terminal
        self._console = console
        self._plain_every = None if quiet or self.enabled else plain_every
        self._t0 = self._last_plain = time.perf_counter()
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
        self._maybe_plain_line()

    def _maybe_plain_line(self) -> None:
        now = time.perf_counter()
        if self._plain_every is None or now - self._last_plain < self._plain_every:
            return
        self._last_plain = now
        tasks = self._bar.tasks
        done, total = sum(t.completed for t in tasks), sum(t.total or 0 for t in tasks)
        rate = done / (now - self._t0)
        eta = f", ETA {(total - done) / rate:.0f} s" if rate > 0 else ""
        evals = [t.fields["last_eval"] for t in tasks if t.fields["last_eval"] != "-"]
        last = f", last eval {' '.join(evals)}" if evals else ""
        self._console.print(Text(f"progress: {done:.0f}/{total:.0f} seed-updates "
                                 f"({100 * done / max(total, 1):.0f}%), {rate:.0f} "
                                 f"seed-updates/s{eta}{last}"), soft_wrap=True)

    def _done(self, task) -> float:
        return self._bar.tasks[self._rows.index(task)].completed
