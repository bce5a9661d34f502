"""What `offbench sweep` writes besides the run files: the website after its tables (as
`offbench leaderboard build` writes it; `--no-tables` skips both), and with
`--logger tensorboard` each run's TensorBoard file, written back by the driver."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from offbench.runs import read_jsonl
from tests._cli import run
from tests.test_sweep import GRID

pytest.importorskip("tensorboard")

PROTOCOL = f"""\
runs = "runs"
tables = "lb"
algos = ["dql"]
datasets = ["{GRID}"]
seeds = "0-1"

[settings]
num_updates = 60
eval_every = 30
eval_episodes = 1
hidden = "32,32"
batch_size = 32
"""


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _eval_scalars(run_dir: Path) -> list[tuple[int, np.float32]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = [p for p in (run_dir / "tb").iterdir() if "tfevents" in p.name]
    assert len(files) == 1, files
    acc = EventAccumulator(str(run_dir / "tb"), purge_orphaned_data=False)
    acc.Reload()
    return [(e.step, np.float32(e.value)) for e in acc.Scalars("eval/mean_return")]


def test_tensorboard_files_come_back_and_the_site_is_built_as_leaderboard_build(tmp_path):
    path = tmp_path / "protocol.toml"
    path.write_text(PROTOCOL)
    res = run("sweep", "--protocol", str(path), "--logger", "tensorboard", "--no-tables",
              "--json", "--workers", "2")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["counts"]["done"] == 1
    assert not (tmp_path / "lb").exists()  # --no-tables: no tables, no site
    runs = tmp_path / "runs"
    for seed in (0, 1):
        run_dir = runs / "offbench__gridworld__random-v0" / "dql" / f"seed{seed}"
        evals = read_jsonl(run_dir / "evals.jsonl")
        assert [r["update"] for r in evals] == [30, 60]
        assert _eval_scalars(run_dir) == [(r["update"], np.float32(r["mean_return"]))
                                          for r in evals]
    # the finished sweep again, with its tables: nothing trained, tables and site built
    res = run("sweep", "--protocol", str(path), "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["nothing_to_do"] and doc["tables"]["leaderboards"] == [GRID]
    site = tmp_path / "lb" / "site"
    assert doc["tables"]["site"] == str(site / "index.html") and (site / "index.html").exists()
    made = _files(tmp_path / "lb")
    assert any(name.startswith("site/") and name.endswith(".html") and name != "site/index.html"
               for name in made)  # a dataset page besides the index
    res = run("leaderboard", "build", "--runs", str(runs), "--out", str(tmp_path / "lb"))
    assert res.exit_code == 0, res.output
    assert _files(tmp_path / "lb") == made  # tables and site, byte for byte
