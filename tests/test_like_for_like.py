"""Like-for-like: compare, leaderboard build and qerror refuse to mix run protocols.

Synthetic runs (tests/_report_fixtures.py) for the refusals and their wording; tiny real
runs for what --run-missing and qerror train.
"""

from __future__ import annotations

import json

import pytest

from offbench.errors import BadProtocolError
from offbench.report.protocols import planned_protocol, seed_ranges
from offbench.report.runs_index import scan_runs
from offbench.runs import run_path
from tests._cli import one_line_failure, run_subprocess
from tests._report_fixtures import DS, EXPECTED_SHA, GRID_DS, make_run, write_grid_dataset

TINY = ["--seeds", "0", "--set", "hidden=16", "--set", "batch_size=16"]


def _runs(root, algo, seeds, evals, **kw):
    for seed in seeds:
        make_run(root, algo, seed, [10.0 * (k + 1) for k in range(evals)], **kw)


def test_seed_ranges_use_the_seeds_syntax():
    assert seed_ranges([4, 0, 1, 2, 6, 7]) == "0-2,4,6-7"
    assert seed_ranges([3]) == "3" and seed_ranges([]) == ""


@pytest.mark.slow
def test_compare_refuses_3000_beside_10000_updates_naming_the_runs(tmp_path):
    root = tmp_path / "runs"
    _runs(root, "dql", range(5), 10, eval_every=1000)  # 10 evaluations: 10,000 updates
    _runs(root, "diql", range(5), 3, eval_every=1000)  # 3 evaluations: 3,000 updates
    proc = run_subprocess("compare", "--algos", "dql,diql", "--runs", root)
    one_line_failure(proc, "dql seeds 0-4: 10000 updates; diql seeds 0-4: 3000 updates")
    assert "--allow-mixed" in proc.stdout + proc.stderr
    proc = run_subprocess("compare", "--algos", "dql,diql", "--runs", root, "--allow-mixed",
                          "--json")
    assert proc.returncode == 0, proc.stderr
    section = json.loads(proc.stdout)["datasets"][0]
    assert section["mixed_protocols"] == ("dql seeds 0-4: 10000 updates; "
                                          "diql seeds 0-4: 3000 updates")
    # the same runs compared with themselves only are like for like
    proc = run_subprocess("compare", "--algos", "dql,nosuch", "--runs", root, "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["datasets"][0]["mixed_protocols"] is None


def test_leaderboard_build_refuses_to_mix_precisions(tmp_path):
    root, out = tmp_path / "runs", tmp_path / "board"
    _runs(root, "dql", range(3), 3)  # no precision recorded: fp32, as before bf16 existed
    _runs(root, "dql", [3, 4], 3, precision="bf16")
    _runs(root, "cql", range(2), 3, precision="fp32")
    proc = run_subprocess("leaderboard", "build", "--runs", root, "--out", out, "--no-curves", "--no-site")
    one_line_failure(proc, "cql seeds 0-1, dql seeds 0-2: fp32; dql seeds 3-4: bf16")
    assert not out.exists()  # refused before anything was written
    proc = run_subprocess("leaderboard", "build", "--runs", root, "--out", out, "--no-curves", "--no-site",
                          "--allow-mixed")
    assert proc.returncode == 0, proc.stderr
    assert "mixed protocols" in proc.stdout
    md = (out / "test__synth__cart-v0.md").read_text()
    assert "MIXED PROTOCOLS (built with --allow-mixed" in md and "bf16" in md


def test_only_the_fields_that_differ_are_named(tmp_path):
    root = tmp_path / "runs"
    _runs(root, "dql", range(3), 3, eval_every=100)  # 300 updates, eval every 100
    _runs(root, "dql", [3, 4], 6, eval_every=50)  # 300 updates too, eval every 50
    _runs(root, "iql", range(2), 3, eval_every=100, eval_episodes=5)
    index = scan_runs(root, expected_sha=EXPECTED_SHA)
    from offbench.report.protocols import mixed

    assert mixed(index.runs) == ("dql seeds 0-2: eval every 100, 2 eval episodes; "
                                 "iql seeds 0-1: eval every 100, 5 eval episodes; "
                                 "dql seeds 3-4: eval every 50, 2 eval episodes")
    assert mixed(index.select(DS, "iql")) is None


def test_other_datasets_may_have_their_own_protocol(tmp_path):
    from offbench.report.leaderboard import build_leaderboards
    from tests._report_fixtures import DS2

    root = tmp_path / "runs"
    _runs(root, "dql", range(2), 3)
    _runs(root, "dql", range(2), 5, dataset_id=DS2, eval_every=7)
    result = build_leaderboards(root, tmp_path / "b", expected_sha=EXPECTED_SHA, curves=False)
    assert result["mixed_protocols"] == {} and sorted(result["datasets"]) == sorted([DS, DS2])


def test_planned_protocol_follows_the_existing_runs_and_refuses_a_clashing_flag(tmp_path):
    root = tmp_path / "runs"
    _runs(root, "dql", range(2), 4, eval_every=250, eval_episodes=3, precision="bf16")
    existing = scan_runs(root, expected_sha=EXPECTED_SHA).runs
    plan = planned_protocol(existing, {"hidden": "16"}, DS, False, "compare --run-missing")
    assert (plan.num_updates, plan.eval_every, plan.eval_episodes, plan.precision) == (
        1000, 250, 3, "bf16")
    same = planned_protocol(existing, {"num_updates": 1000}, DS, False, "compare")
    assert same == plan
    with pytest.raises(BadProtocolError, match=r"the runs there \(dql seeds 0-1\) have 1000 "
                       "updates, --steps asks for 3000 updates"):
        planned_protocol(existing, {"num_updates": 3000}, DS, False, "compare --run-missing")
    mixed_ok = planned_protocol(existing, {"num_updates": 3000}, DS, True, "compare")
    assert mixed_ok.num_updates == 3000
    # no runs yet: the flags over the defaults
    fresh = planned_protocol([], {"eval_every": 10}, DS, False, "qerror")
    assert (fresh.num_updates, fresh.eval_every, fresh.precision) == (5000, 10, "fp32")


def _protocol(root, algo, seed=0):
    config = json.loads((run_path(root, GRID_DS, algo, seed) / "config.json").read_text())
    p = config["protocol"]
    return p["num_updates"], p["eval_every"], p["eval_episodes"], p["precision"]


def test_run_missing_trains_with_the_compared_runs_protocol(tmp_path):
    from offbench.train import TrainRequest, run_seeds

    write_grid_dataset()
    root = tmp_path / "runs"
    run_seeds(TrainRequest.build("dql", GRID_DS, [0], root, {
        "num_updates": 40, "eval_every": 20, "eval_episodes": 1, "hidden": "16",
        "batch_size": "16"}, quiet=True))
    args = ["compare", "--algos", "dql,bc", "--datasets", GRID_DS, "--runs", root,
            "--run-missing", *TINY]
    # a flag that would make bc's runs differ from dql's is refused before training
    proc = run_subprocess(*args, "--steps", "60")
    one_line_failure(proc, "(dql seed 0) have 40 updates, --steps asks for 60 updates")
    assert not run_path(root, GRID_DS, "bc", 0).exists()
    proc = run_subprocess(*args, "--json")  # no protocol flags: dql's protocol, not 5000/1000
    assert proc.returncode == 0, proc.stderr
    assert _protocol(root, "bc") == _protocol(root, "dql") == (40, 20, 1, "fp32")
    assert json.loads(proc.stdout)["datasets"][0]["mixed_protocols"] is None


@pytest.mark.slow
def test_qerror_steps_beside_runs_of_another_length_is_refused(tmp_path):
    write_grid_dataset()
    root, out = tmp_path / "runs", tmp_path / "tables"
    common = ["qerror", "--algos", "dql", "--dataset", GRID_DS, "--runs", root, "--out", out,
              "--no-figure", "--no-maps", *TINY]
    proc = run_subprocess(*common, "--steps", "20", "--eval-every", "20", "--eval-episodes", "1")
    assert proc.returncode == 0, proc.stderr
    ckpt = run_path(root, GRID_DS, "dql", 0) / "checkpoint.pt"
    stamp = ckpt.stat().st_mtime_ns
    proc = run_subprocess(*common, "--steps", "60")
    one_line_failure(proc, "(dql seed 0) have 20 updates, --steps asks for 60 updates")
    assert ckpt.stat().st_mtime_ns == stamp  # neither reused as if 60 nor retrained
    # without --steps the existing runs decide, and a missing algorithm trains to match
    proc = run_subprocess(*common, "--algos", "cql", "--json")  # --algos repeats: dql, cql
    assert proc.returncode == 0, proc.stderr
    assert {r["algo"]: r["num_updates"] for r in json.loads(proc.stdout)["rows"]} == {
        "dql": [20], "cql": [20]}
    assert ckpt.stat().st_mtime_ns == stamp and _protocol(root, "cql") == (20, 20, 1, "fp32")


def test_ensure_runs_never_reuses_a_run_of_another_protocol(tmp_path):
    from offbench.data import load_dataset
    from offbench.train import RunProtocol, TrainRequest, ensure_runs

    write_grid_dataset()
    root = tmp_path / "runs"
    opts = {"hidden": "16", "batch_size": "16"}

    def request(protocol: RunProtocol) -> TrainRequest:
        return TrainRequest.build("dql", GRID_DS, [0], root, opts, protocol=protocol,
                                  resume=True, quiet=True)

    short = RunProtocol(num_updates=20, eval_every=20, eval_episodes=1)
    ensure_runs(request(short), load_dataset(GRID_DS))
    longer = RunProtocol(num_updates=40, eval_every=20, eval_episodes=1)
    with pytest.raises(BadProtocolError, match="num_updates = 20, this command asks for 40"):
        ensure_runs(request(longer), load_dataset(GRID_DS))
    # allowed to mix: the complete run is kept as it is
    [path] = ensure_runs(request(longer), load_dataset(GRID_DS), allow_mixed=True)
    assert json.loads((path / "summary.json").read_text())["num_updates"] == 20
