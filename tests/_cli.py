"""CLI test helpers shared by every CLI test module."""

from __future__ import annotations

from typer.testing import CliRunner

from offbench.cli import app

runner = CliRunner()


def run(*args):
    """Invoke ``offbench ARGS...`` in-process."""
    return runner.invoke(app, list(args))


def one_line_error(result, pattern):
    """A user error: exit code 2, no traceback, one (possibly wrapped) line naming ``pattern``."""
    assert result.exit_code == 2, result.output
    text = result.output.strip()
    assert "Traceback" not in text
    assert len(text.splitlines()) <= 3, text  # rich may wrap one long line
    assert pattern in " ".join(text.split()), text
