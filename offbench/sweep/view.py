"""The live view of a sweep: cell counts, seed-updates/s, ETA, and the running cells.

Drawn on stderr only when it is a terminal (quiet otherwise, and with ``--json``).
"""

from __future__ import annotations

import time

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from offbench.sweep.driver import CellState


class SweepView:
    def __init__(self, quiet: bool) -> None:
        self.console = Console(stderr=True)
        self.enabled = not quiet and self.console.is_terminal
        self._live = Live(console=self.console, refresh_per_second=4, transient=False) \
            if self.enabled else None
        self._t0 = time.perf_counter()

    def __enter__(self) -> SweepView:
        if self._live:
            self._live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._live:
            self._live.__exit__(*exc)

    def update(self, states: list[CellState]) -> None:
        if self._live:
            self._live.update(render(states, time.perf_counter() - self._t0))


def render(states: list[CellState], elapsed: float) -> Group:
    counts = {k: sum(s.status == k for s in states)
              for k in ("queued", "running", "done", "failed", "complete")}
    todo = [s for s in states if s.status != "complete"]
    total = sum(s.seed_updates for s in todo)
    done = sum(s.done_updates if s.status == "running" else
               s.seed_updates if s.status == "done" else 0 for s in todo)
    rate = done / elapsed if elapsed > 0 else 0.0
    eta = f"{(total - done) / rate:.0f} s" if rate > 0 else "-"
    head = Text(f"cells: {counts['queued']} queued, {counts['running']} running, "
                f"{counts['done']} done, {counts['failed']} failed, {counts['complete']} "
                f"already complete | {done}/{total} seed-updates, {rate:.0f}/s, ETA {eta}")
    table = Table(box=None, show_header=False, pad_edge=False)
    for s in states:
        if s.status == "running":
            table.add_row(s.cell.key, f"attempt {s.attempts}",
                          f"{s.done_updates}/{s.seed_updates}")
        elif s.status == "failed" or (s.status == "queued" and s.error):
            table.add_row(Text(s.cell.key, style="red"), s.status, Text(s.error or ""))
    return Group(head, table)
