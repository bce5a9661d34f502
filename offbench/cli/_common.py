"""What every CLI module shares: the consoles, JSON output and the one-line error exit."""

from __future__ import annotations

import json
import sys
from typing import Any

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

console = Console()
err_console = Console(stderr=True)


def fail(message: str, code: int = 2) -> None:
    """Print one red line on stderr and exit non-zero (no traceback).

    The message is plain text, never markup: it may quote a hostile mirror's or
    manifest's words, and a stray '[/]' must print, not crash rich.
    """
    err_console.print(Text("error:", style="bold red") + Text(f" {message}"), soft_wrap=True)
    raise typer.Exit(code)


def exit_if_excluded(excluded: list, where: str) -> None:
    """After a report was written: exit 1, with one line on stderr, when runs were left
    out of it (a script must notice; the list itself is ``where``)."""
    if excluded:
        err_console.print(Text(f"{len(excluded)} run(s) excluded, "
                               f"listed with folder and reason {where}; the other runs are reported",
                               style="yellow"), soft_wrap=True)
        raise typer.Exit(1)


def fitted_table(title: Text | str, names: tuple[str, ...], rows: list[tuple], *,
                 whole: tuple[str, ...], drop: tuple[str, ...] = (),
                 right: tuple[str, ...] = ()) -> Table:
    """A table whose ``whole`` columns (ids) are never cut: a cut id names nothing.

    Rich shares a narrow width out by cutting every column with an ellipsis. Here the
    ``drop`` columns go first, in that order, until the rest fits the console; what
    still does not fit wraps onto more lines in the free-text columns. Numbers
    (``right``) are never wrapped either.
    """
    widths = {n: max([len(n), *(len(str(r[i])) for r in rows)]) for i, n in enumerate(names)}
    # A column empty in every row says nothing and costs its header's width.
    keep = [n for i, n in enumerate(names) if not rows or any(str(r[i]) for r in rows)]
    # Free-text columns wrap, so they count at a readable minimum, not at full width.
    need = {n: widths[n] if n in whole or n in drop else min(widths[n], 16) for n in names}
    for name in (n for n in drop if n in keep):
        if sum(need[n] + 3 for n in keep) + 1 <= console.width:
            break
        keep.remove(name)
    table = Table(title=title)
    for name in keep:
        table.add_column(name, min_width=widths[name] if name in whole else None,
                         no_wrap=name in whole or name in right, overflow="fold",
                         justify="right" if name in right else "left")
    for r in rows:
        table.add_row(*(Text(str(r[names.index(n)])) for n in keep))
    return table


def print_json(obj: Any) -> None:
    """Machine-readable output for ``--json``: plain JSON on stdout, nothing else."""
    sys.stdout.write(json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")
