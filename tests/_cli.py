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


def run_subprocess(*args, home=None, timeout=120, env=None, **kwargs):
    """Run ``python -m offbench.cli ARGS...`` as a real process (signals, locks, exit codes).

    ``home`` becomes ``OFFBENCH_HOME`` (default: the test's own, already in the environment).
    Returns the ``CompletedProcess`` with text stdout/stderr.
    """
    import os
    import subprocess
    import sys

    full_env = {**os.environ, **(env or {})}
    if home is not None:
        full_env["OFFBENCH_HOME"] = str(home)
    return subprocess.run([sys.executable, "-m", "offbench.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=full_env,
                          **kwargs)


def one_line_failure(proc, pattern, code=2):
    """A subprocess user error: exit ``code``, no traceback, a short message naming ``pattern``."""
    text = (proc.stdout + proc.stderr).strip()
    assert proc.returncode == code, text
    assert "Traceback" not in text, text
    assert len(text.splitlines()) <= 3, text
    assert pattern in " ".join(text.split()), text
