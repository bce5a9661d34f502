"""A run's final weights (``leaderboard pack --keep-weights``): the checkpoint less its
optimizer states and Q-target copy, read by ``load_agent`` and ``offbench ope`` from a
packed archive, acting exactly as the checkpoint's agent does."""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pytest
import torch
from _cli import run
from _report_fixtures import GRID_DS, write_grid_dataset

from offbench import fit
from offbench.report.packing import pack_runs
from offbench.runs import (
    CHECKPOINT,
    WEIGHTS,
    final_weights_bytes,
    load_agent,
    load_checkpoint,
    parse_archive,
    run_path,
)

TINY = {"steps": 40, "eval_every": 40, "eval_episodes": 1, "hidden": (16,),
        "batch_size": 16, "quiet": True, "workers": 1}


def _obs(agent, n: int = 32) -> torch.Tensor:
    return torch.randn(n, agent.obs_dim, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("algo", ["dql", "diql"])
def test_weights_keep_the_networks_and_act_as_the_checkpoint(tmp_path, algo):
    write_grid_dataset()
    fit(algo, GRID_DS, seeds=0, out=tmp_path / "runs", **TINY)
    run_dir = run_path(tmp_path / "runs", GRID_DS, algo, 0)
    full = load_agent(run_dir)
    data = final_weights_bytes(run_dir / CHECKPOINT)
    kept = torch.load(io.BytesIO(data), weights_only=True)["agent"]
    assert "q" in kept and "q_target" not in kept
    assert not any(k.endswith("_opt") for k in kept)  # no optimizer state
    if algo == "diql":
        assert {"v", "rnd"} <= set(kept)  # its RND's fixed random target is a network
    assert len(data) < (run_dir / CHECKPOINT).stat().st_size / 2
    alone = tmp_path / "alone" / run_dir.relative_to(tmp_path / "runs")
    shutil.copytree(run_dir, alone)
    (alone / CHECKPOINT).unlink()
    (alone / WEIGHTS).write_bytes(data)
    agent = load_agent(alone)
    obs = _obs(agent)
    assert torch.equal(agent.q_values(obs), full.q_values(obs))
    assert torch.equal(agent.act(obs), full.act(obs))
    # the dropped target is the online net again, not fresh random weights
    assert torch.equal(agent.q_target(obs), agent.q(obs))
    assert agent.updates_done == load_checkpoint(run_dir / CHECKPOINT)["update"]


def test_ope_reads_a_packed_run_that_keeps_only_its_weights(tmp_path):
    write_grid_dataset()
    runs = tmp_path / "runs"
    fit("dql", GRID_DS, seeds=[0, 1], out=runs, split="train", **TINY)
    before = load_agent(run_path(runs, GRID_DS, "dql", 1))
    result = pack_runs(runs, keep_weights=True)
    assert result["packed_runs"] == 2 and not run_path(runs, GRID_DS, "dql", 1).exists()
    archive = next(runs.glob("*.tar.gz"))
    members = parse_archive(archive.read_bytes(), archive.name.removesuffix(".tar.gz"))
    files = members[f"{GRID_DS.replace('/', '__')}/dql/seed1"]
    assert WEIGHTS in files and CHECKPOINT not in files
    size = len(files[WEIGHTS])
    assert 0 < size < 64 << 10  # 2 x 16 hidden units: a few KiB
    packed = load_agent(run_path(runs, GRID_DS, "dql", 1))  # read from the archive
    obs = _obs(packed)
    assert torch.equal(packed.q_values(obs), before.q_values(obs))
    out = tmp_path / "ope"
    res = run("ope", "--runs", str(runs), "--dataset", GRID_DS, "--out", str(out),
              "--fqe-updates", "100", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert [d["run"].split("/", 1)[1] for d in doc["per_run"]] == ["dql/seed0", "dql/seed1"]
    for d in doc["per_run"]:
        assert d["split"]["trained_on_heldout"] is False
        assert np.isfinite(d["estimates"]["td"]["value"])
        assert d["estimates"]["td"]["details"]["heldout"] is True


def test_pack_without_keep_weights_still_refuses_a_checkpoint(tmp_path):
    write_grid_dataset()
    fit("bc", GRID_DS, seeds=0, out=tmp_path, **TINY)
    res = run("leaderboard", "pack", "--runs", str(tmp_path))
    assert res.exit_code == 2 and "--keep-weights" in " ".join(res.output.split())
