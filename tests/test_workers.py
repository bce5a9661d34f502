"""The worker plan of `offbench eval`: balanced shares, head pieces before tail pieces, and
seeds whose numbers do not depend on the plan (a seed cut between two workers included)."""

from __future__ import annotations

import json

import pytest
import torch

from offbench.runs import load_checkpoint, read_jsonl, run_path
from offbench.train.seeds import Piece, plan_pieces, stack_groups
from tests._agent_fixtures import install_cartpole
from tests._cli import run_subprocess

FAST = ["--set", "hidden=16,16", "--set", "batch_size=32", "--quiet"]


def _check_plan(shares, starts, n, every):
    """Every seed covered exactly once from its start to n; balanced; no piece before the
    piece it continues in its own worker; head pieces end on a checkpoint."""
    loads = [sum(p.stop - p.start for p in share) for share in shares]
    assert max(loads) - min(loads) <= every, loads
    ends = {(p.seed, p.stop): (w, i) for w, sh in enumerate(shares) for i, p in enumerate(sh)}
    for w, share in enumerate(shares):
        for i, p in enumerate(share):
            assert p.stop == n or p.stop % every == 0, p
            if p.start != starts[p.seed]:
                where = ends[(p.seed, p.start)]
                assert where[0] != w or where[1] < i, (p, where)
    for seed, start in starts.items():
        pieces = sorted((p for sh in shares for p in sh if p.seed == seed), key=lambda p: p.start)
        assert pieces[0].start == start and pieces[-1].stop == n
        assert all(a.stop == b.start for a, b in zip(pieces, pieces[1:], strict=False))


@pytest.mark.parametrize("starts, workers", [
    ({s: 0 for s in range(5)}, 2), ({s: 0 for s in range(5)}, 3), ({s: 0 for s in range(7)}, 4),
    ({s: 0 for s in range(4)}, 2), ({0: 2000, 1: 0, 2: 4000}, 2), ({0: 0, 1: 3000}, 2),
])
def test_plan_is_balanced_and_ordered(starts, workers):
    shares = plan_pieces(starts, 5000, 1000, workers)
    assert len(shares) == workers
    _check_plan(shares, starts, 5000, 1000)


def test_five_seeds_on_two_workers_cut_one_seed_head_first_tail_last():
    shares = plan_pieces({s: 0 for s in range(5)}, 5000, 1000, 2)
    assert shares == [[Piece(2, 0, 2000), Piece(0, 0, 5000), Piece(1, 0, 5000)],
                      [Piece(3, 0, 5000), Piece(4, 0, 5000), Piece(2, 2000, 5000)]]
    assert [len(g) for g in stack_groups(shares[1], True)] == [2, 1]
    assert [len(g) for g in stack_groups(shares[1], False)] == [1, 1, 1]


def test_a_finished_checkpoint_without_summary_is_still_planned():
    shares = plan_pieces({0: 5000, 1: 0}, 5000, 1000, 2)
    assert Piece(0, 5000, 5000) in [p for sh in shares for p in sh]


def _agent(run_dir):
    return load_checkpoint(run_dir / "checkpoint.pt")["agent"]


def _same(a, b):
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.parametrize("algo", ["dql", "diql"])
@pytest.mark.slow
def test_a_seed_cut_between_workers_equals_the_one_worker_run(algo, tmp_path):
    """3 seeds x 200 updates on 2 workers: seed 1 is cut at update 100 (its head in the
    parent, its tail in the worker); every file equals the one-process run's."""
    did = install_cartpole(steps=1500)
    common = ["eval", "--algo", algo, "--dataset", did, "--seeds", "0-2", "--steps", "200",
              "--eval-every", "50", "--eval-episodes", "1", *FAST]
    if algo == "diql":
        common += ["--set", "rnd_updates=10"]
    for workers in ("1", "2"):
        proc = run_subprocess(*common, "--workers", workers, "--out", tmp_path / workers,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
    for seed in range(3):
        one, two = (run_path(tmp_path / w, did, algo, seed) for w in ("1", "2"))
        for name in ("metrics.jsonl", "evals.jsonl"):
            assert (one / name).read_bytes() == (two / name).read_bytes(), (seed, name)
        assert _same(_agent(one), _agent(two)), seed
        summary = json.loads((two / "summary.json").read_text())
        assert summary["resumed_from"] is None and summary["final_update"] == 200
        assert summary["train_time_s"] > 0
    cut = run_path(tmp_path / "2", did, algo, 1)
    assert [e["update"] for e in read_jsonl(cut / "evals.jsonl")] == [50, 100, 150, 200]
