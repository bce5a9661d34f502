"""The Python API (offbench.fit / load_agent / evaluate) and the docs' snippet of it (docs/api.md)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import offbench
from offbench.errors import DamagedDataError, InvalidInputError
from offbench.runs import read_json, read_jsonl, run_path
from tests._agent_fixtures import install_cartpole
from tests._docs import docs_text

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"steps": 40, "eval_every": 20, "eval_episodes": 3, "hidden": (16,), "batch_size": 32,
         "quiet": True}


def test_the_readme_snippet_runs(tmp_path):
    found = re.search(r"<!-- api-snippet -->\s*```python\n(.*?)```\s*<!-- /api-snippet -->",
                      docs_text(), re.S)
    assert found, "the docs have no ```python block between <!-- api-snippet --> markers"
    proc = subprocess.run([sys.executable, "-c", found.group(1)], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300, env=os.environ.copy())
    assert proc.returncode == 0, proc.stderr
    assert any(tmp_path.rglob("checkpoint.pt"))  # it trained, in the folder it was run from


def test_import_offbench_imports_no_torch():
    # the API itself (torch) loads when first asked for
    code = ("import sys, offbench; assert 'torch' not in sys.modules, 'torch imported'; "
            "offbench.fit, offbench.load_agent, offbench.evaluate; "
            "import offbench.train.loop; assert callable(offbench.fit); "
            "assert offbench.train.__name__ == 'offbench.train'")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_fit_writes_the_runs_offbench_eval_writes(tmp_path):
    dataset_id = install_cartpole(steps=1500)
    result = offbench.fit("dql", dataset=dataset_id, seeds="0-1", out=tmp_path, lr="1e-3",
                          **SMALL)
    assert result.run_dirs == [run_path(tmp_path, dataset_id, "dql", s) for s in (0, 1)]
    for run_dir, summary in zip(result.run_dirs, result.summaries, strict=True):
        assert {**read_json(run_dir / "summary.json"), "run_dir": str(run_dir)} == summary
        config = read_json(run_dir / "config.json")
        assert (config["config"]["hidden"], config["config"]["lr"]) == ([16], 1e-3)
        assert config["protocol"]["num_updates"] == 40
        assert [e["update"] for e in read_jsonl(run_dir / "evals.jsonl")] == [20, 40]
    assert result.final_returns == [s["final_return"] for s in result.summaries]
    norms = [s["final_normalized"] for s in result.summaries]
    assert result.mean_final_normalized == pytest.approx(sum(norms) / 2)


@pytest.mark.parametrize("algo", ["iql", "tests._agent_fixtures:ToyAgent"])
def test_a_loaded_agent_replays_the_runs_final_evaluation(algo, tmp_path):
    dataset_id = install_cartpole(steps=1500)
    over = {**SMALL, "hidden": (16,)} if algo == "iql" else {
        "steps": 40, "eval_every": 20, "eval_episodes": 3, "quiet": True}
    run_dir = offbench.fit(algo, dataset=dataset_id, seeds=[1], out=tmp_path, **over).run_dirs[0]
    rng = torch.get_rng_state()
    agent = offbench.load_agent(run_dir)
    assert torch.equal(torch.get_rng_state(), rng)  # building it left the caller's RNG alone
    final = read_jsonl(run_dir / "evals.jsonl")[-1]
    again = offbench.evaluate(run_dir)
    assert again["returns"] == final["returns"] and again["normalized"] == final["normalized"]
    assert again["mean_return"] == final["mean_return"]
    obs = torch.zeros(5, 4)
    assert agent.act(obs).shape == (5,)
    other = offbench.evaluate(agent, episodes=2, dataset=dataset_id, seed=123)
    assert len(other["returns"]) == 2 and other["normalized"] is not None


def test_load_agent_and_evaluate_mistakes_are_one_line(tmp_path):
    with pytest.raises(InvalidInputError, match="holds no config.json: not a run folder"):
        offbench.load_agent(tmp_path)
    dataset_id = install_cartpole(steps=1500)
    run_dir = offbench.fit("bc", dataset=dataset_id, seeds=0, out=tmp_path, **SMALL).run_dirs[0]
    agent = offbench.load_agent(run_dir)
    with pytest.raises(InvalidInputError, match="needs dataset=ID"):
        offbench.evaluate(agent)
    with pytest.raises(InvalidInputError, match="episodes must be a positive integer"):
        offbench.evaluate(run_dir, episodes=0)
    (run_dir / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DamagedDataError, match="weights-only checkpoint"):
        offbench.load_agent(run_dir)


@pytest.mark.parametrize("seeds", [-1, [0, True], "0-x", []])
def test_bad_seeds_are_refused_before_work(seeds, tmp_path):
    with pytest.raises(InvalidInputError, match="seeds"):
        offbench.fit("dql", dataset="no/such/dataset-v0", seeds=seeds, out=tmp_path)
