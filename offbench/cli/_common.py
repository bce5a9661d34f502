"""What every CLI module shares: the consoles, JSON output and the one-line error exit."""

from __future__ import annotations

import json
import sys
from typing import Any

import typer
from rich.console import Console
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


def print_json(obj: Any) -> None:
    """Machine-readable output for ``--json``: plain JSON on stdout, nothing else."""
    sys.stdout.write(json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")
