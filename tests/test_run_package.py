"""The run package owns the run folder: no run file name is spelled outside it, and a
trained agent is rebuilt from its run in one way (``offbench.runs.load_agent``)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from offbench.agents import get_algo, make_config
from offbench.data import load_dataset
from offbench.errors import OffbenchError
from offbench.runs import CHECKPOINT, CONFIG, load_agent, run_path
from offbench.train import loop
from offbench.train.protocol import RunProtocol
from tests._agent_fixtures import install_cartpole

ROOT = Path(__file__).resolve().parents[1]
NAMES = re.compile(r"metrics\.jsonl|evals\.jsonl|summary\.json|checkpoint\.pt|config\.json"
                   r"|weights\.pt")


def test_no_run_file_name_outside_the_run_package():
    package, found = ROOT / "offbench" / "runs", []
    for path in sorted((ROOT / "offbench").rglob("*.py")):
        if package in path.parents:
            continue
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if NAMES.search(line):
                found.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not found, "run file names outside offbench/runs/ (use its constants):\n" + \
        "\n".join(found)


def test_the_scan_sees_a_name(tmp_path):
    # the pattern the scan uses finds each name as source spells it
    for name in ("metrics.jsonl", "evals.jsonl", "summary.json", "checkpoint.pt", "config.json",
                 "weights.pt"):
        assert NAMES.search(f'open(run_dir / "{name}")')
    assert not NAMES.search("summary_json = METRICS")


def _trained(algo: str, tmp_path: Path, monkeypatch):
    """(the agent as training left it, its run folder): a tiny run trained in this process."""
    built = []
    real = loop.stacked_agent

    def keep(*args, **kwargs):
        built.append(real(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(loop, "stacked_agent", keep)
    dataset = load_dataset(install_cartpole(steps=1500))
    config = make_config(get_algo(algo), {"seed": 3, "hidden": (16,), "batch_size": 32})
    run_dir = run_path(tmp_path, dataset.id, algo, 3)
    protocol = RunProtocol(num_updates=40, eval_every=20, eval_episodes=2)
    loop.train(algo, dataset, config, run_dir, protocol, quiet=True)
    return built[0].agent, run_dir


@pytest.mark.parametrize("algo", ["dql", "iql"])
def test_a_loaded_agent_is_the_trained_agent(algo, tmp_path, monkeypatch):
    trained, run_dir = _trained(algo, tmp_path, monkeypatch)
    loaded = load_agent(run_dir)
    obs = torch.randn(64, 4, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():  # training's agent is a stack of one seed: (1, batch, ...)
        want_q, got_q = trained.q_values(obs[None]), loaded.q_values(obs)
    assert got_q.shape == (64, 2) and want_q.shape == (1, 64, 2)
    assert torch.equal(want_q[0], got_q)
    assert torch.equal(trained.act(obs[None])[0], loaded.act(obs))
    # the same agent with dims given (qerror's way) instead of built from the env
    again = load_agent(run_dir, dims=(4, 2))
    assert torch.equal(again.q_values(obs), got_q)


def test_a_missing_or_damaged_checkpoint_is_one_line(tmp_path, monkeypatch):
    _, run_dir = _trained("dql", tmp_path, monkeypatch)
    (run_dir / CHECKPOINT).write_bytes(b"not a checkpoint")
    with pytest.raises(OffbenchError) as damaged:
        load_agent(run_dir)
    (run_dir / CHECKPOINT).unlink()
    with pytest.raises(OffbenchError) as missing:
        load_agent(run_dir)
    (run_dir / CONFIG).write_text("[1, 2]")
    (run_dir / CHECKPOINT).write_bytes(b"")
    with pytest.raises(OffbenchError) as bad_config:
        load_agent(run_dir)
    for err, says in ((damaged, "weights-only checkpoint"), (missing, f"holds no {CHECKPOINT}"),
                      (bad_config, f"is not a run's {CONFIG}")):
        text = str(err.value)
        assert says in text and "\n" not in text, text
