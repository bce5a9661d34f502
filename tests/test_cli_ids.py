"""Ids are never cut: at 80 columns and in a pipe, every table shows each id whole."""

from __future__ import annotations

import re
from pathlib import Path

from offbench.data.catalog import standard_ids
from tests._cli import run_subprocess

ROOT = Path(__file__).resolve().parents[1]


def _cells(text: str) -> set[str]:
    """Every table cell's text, one cell per line part (borders of any box style)."""
    return {c.strip() for line in text.splitlines() for c in re.split(r"[│┃|]", line)}


def test_datasets_list_at_80_columns_shows_every_id_whole(tmp_path):
    proc = run_subprocess("datasets", "list", home=tmp_path, env={"COLUMNS": "80"})
    assert proc.returncode == 0, proc.stderr
    cells = _cells(proc.stdout)
    assert "…" not in proc.stdout
    assert all(len(line) <= 80 for line in proc.stdout.splitlines())
    missing = [i for i in standard_ids() if i not in cells]
    assert not missing, proc.stdout


def test_sweep_dry_run_in_a_pipe_shows_every_dataset_id_whole(tmp_path):
    # stdout is a pipe here (capture_output), and no COLUMNS: rich's default width.
    proc = run_subprocess("sweep", "--protocol", ROOT / "leaderboards" / "protocol.toml",
                          "--dry-run", home=tmp_path, env={"COLUMNS": ""}, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    cells = _cells(proc.stdout)
    assert "…" not in proc.stdout
    protocol_ids = set(re.findall(r'"(offbench/[\w\-./]+-v\d+)"',
                                  (ROOT / "leaderboards" / "protocol.toml").read_text()))
    assert protocol_ids and protocol_ids <= cells, proc.stdout
