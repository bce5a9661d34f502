"""Live progress of `offbench eval` on a terminal: a row per worker while it trains, from
the worker processes too; nothing with --quiet."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

from offbench.train.progress import Display
from tests._agent_fixtures import install_cartpole

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--set", "hidden=16,16", "--set", "batch_size=32", "--eval-episodes", "1"]


def _in_pty(args: list[str], until: list[bytes], timeout: float = 300):
    """Run ``offbench ARGS`` on a pseudo-terminal; returns (output read by the time every
    ``until`` text had appeared or None, all output, exit code)."""
    master, slave = pty.openpty()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "160"}
    proc = subprocess.Popen([sys.executable, "-m", "offbench.cli", *args], cwd=ROOT, env=env,
                            stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    out, seen, deadline = b"", None, time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.2)
            try:
                chunk = os.read(master, 65536) if ready else b""
            except OSError:  # the child closed the terminal
                break
            if ready and not chunk:
                break
            out += chunk
            if seen is None and all(t in out for t in until):
                seen = out
    finally:
        proc.kill() if proc.poll() is None else None
        proc.wait()
        os.close(master)
    return seen, out, proc.returncode


def test_two_workers_show_a_live_row_each(tmp_path):
    did = install_cartpole(steps=1500)
    args = ["eval", "--algo", "diql", "--dataset", did, "--seeds", "0-2", "--steps", "600",
            "--eval-every", "100", "--workers", "2", "--set", "rnd_updates=50", *FAST,
            "--out", str(tmp_path)]
    seen, out, code = _in_pty(args, [b"w0 seeds", b"w1 seeds", b"seed-updates/s"])
    assert code == 0, out.decode(errors="replace")[-2000:]
    assert seen is not None, out.decode(errors="replace")[-2000:]
    assert b"final evaluation" not in seen  # the rows came while training, not after it
    assert b"w1 seeds 2,1[300:]" in seen  # the worker's row: seed 2, then seed 1's tail


def test_quiet_shows_no_progress_on_a_terminal(tmp_path):
    did = install_cartpole(steps=1500)
    args = ["eval", "--algo", "bc", "--dataset", did, "--seeds", "0-1", "--steps", "40",
            "--eval-every", "20", "--workers", "2", *FAST, "--out", str(tmp_path), "--quiet"]
    _, out, code = _in_pty(args, [])
    assert code == 0, out.decode(errors="replace")[-2000:]
    assert b"final evaluation" in out and b"seed-updates/s eval" not in out
    assert b"w0 seeds" not in out


def test_without_a_terminal_the_display_prints_plain_progress_lines(capsys):
    with Display(["dql seeds 0-1", "dql seeds 2"], [200, 100], quiet=False,
                 plain_every=0.0) as display:
        display.handle(0, {"state": "training"})
        display.handle(0, {"updates": 50, "seeds": 2, "last_eval": [12.5, 13.0]})
        display.handle(1, {"updates": 25, "seeds": 1, "last_eval": None})
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("progress: 100/300 seed-updates (33%)"), lines
    assert lines[1].startswith("progress: 125/300 seed-updates (42%)"), lines
    assert "last eval 12.5/13.0" in lines[1] and "ETA" in lines[1]


def test_quiet_prints_no_plain_progress_line(capsys):
    with Display(["dql seeds 0"], [100], quiet=True, plain_every=0.0) as display:
        display.handle(0, {"updates": 50, "seeds": 1, "last_eval": None})
    assert capsys.readouterr().err == ""
