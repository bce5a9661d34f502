"""The committed leaderboard is a function of its packed runs: `offbench leaderboard build`
over `leaderboards/runs` (the per-dataset archives) rewrites every committed table, the
Markdown, CSV, JSON and curve PNG of each dataset and the README, byte for byte.

It runs on a copy (tables and runs, no site), as a real process, so the checkout is never
written to."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests._cli import run_subprocess

COMMITTED = Path(__file__).resolve().parents[1] / "leaderboards"


@pytest.mark.slow
def test_building_over_the_packed_runs_reproduces_every_committed_table(tmp_path):
    copy = tmp_path / "leaderboards"
    shutil.copytree(COMMITTED, copy, ignore=shutil.ignore_patterns("site"))
    tables = sorted(p.name for p in COMMITTED.iterdir() if p.is_file()
                    and p.suffix in (".md", ".csv", ".json", ".png") and "-qerror" not in p.name
                    and not p.name.endswith(("-coverage.png", "-policy.png"))
                    and p.name != "COMMITTED.md")
    for name in tables:
        (copy / name).unlink()  # each one must be written again, not merely left as it was
    proc = run_subprocess("leaderboard", "build", "--runs", copy / "runs", "--out", copy,
                          "--no-site")
    assert proc.returncode == 0, proc.stderr
    assert len(tables) == 27 * 4 + 1  # four files per dataset and the README
    differ = [n for n in tables if (copy / n).read_bytes() != (COMMITTED / n).read_bytes()]
    assert differ == []
