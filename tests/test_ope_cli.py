"""`offbench ope` end to end on tiny grid-world runs, and its one-line refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _cli import one_line_error, run
from _report_fixtures import GRID_DS, write_grid_dataset

TINY = ["--steps", "40", "--eval-every", "40", "--eval-episodes", "1", "--set", "hidden=16",
        "--set", "batch_size=16", "--quiet"]
FAST_FQE = ["--fqe-updates", "200"]


@pytest.fixture
def grid_runs(tmp_path):
    write_grid_dataset()
    runs = tmp_path / "runs"
    for algo in ("dql", "bc"):
        res = run("eval", "--algo", algo, "--dataset", GRID_DS, "--seeds", "0-2" if algo ==
                  "dql" else "0", "--out", str(runs), *TINY)
        assert res.exit_code == 0, res.output
    return runs


def test_ope_writes_json_per_run_and_a_table_with_exact_errors(grid_runs, tmp_path):
    out = tmp_path / "ope"
    res = run("ope", "--runs", str(grid_runs), "--dataset", GRID_DS, "--out", str(out),
              *FAST_FQE, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["grid_world"] and len(doc["per_run"]) == 4
    files = sorted(p.name for p in out.glob("*-seed*.json"))
    assert files == ["bc-seed0.json", "dql-seed0.json", "dql-seed1.json", "dql-seed2.json"]
    by_run = {d["run"].split("/", 1)[1]: d for d in doc["per_run"]}
    assert set(by_run["bc/seed0"]["estimates"]) == {"fqe", "agree"}  # no Q-values: skipped
    dql = by_run["dql/seed0"]["estimates"]
    assert set(dql) == {"fqe", "init_q", "td", "agree"}
    for name in ("fqe", "init_q"):  # value estimates carry the exact error against V^pi
        assert dql[name]["exact_error"] == pytest.approx(dql[name]["value"]
                                                         - dql[name]["exact_value"])
    assert 0.0 <= dql["agree"]["value"] <= 1.0 and dql["td"]["value"] >= 0.0
    assert by_run["dql/seed0"]["online"]["update"] == 40
    # 4 runs with online scores: DOPE metrics for every estimator
    assert set(doc["metrics"]) == {"fqe", "agree", "init_q", "td"}
    assert doc["metrics"]["init_q"]["policies"] == 3
    text = (out / "ope.md").read_text()
    assert "V^pi exact" in text and "regret@1" in text and "dql/seed2" in text
    assert np.isfinite(doc["metrics"]["fqe"]["regret_at_1"])


def test_ope_refuses_bad_input_in_one_line(grid_runs, tmp_path):
    base = ["ope", "--runs", str(grid_runs), "--dataset", GRID_DS, *FAST_FQE]
    one_line_error(run(*base, "--estimators", "td", "--algos", "bc", "--out",
                       str(tmp_path / "a")), "need(s) Q-values, but bc")
    (grid_runs / GRID_DS.replace("/", "__") / "dql" / "seed1" / "checkpoint.pt").unlink()
    one_line_error(run(*base, "--out", str(tmp_path / "b")), "has no checkpoint.pt")
    one_line_error(run(*base, "--estimators", "fqq"), "Did you mean 'fqe'")
    one_line_error(run(*base, "--fqe-updates", "0"), "--fqe-updates must be")
    one_line_error(run(*base, "--algos", "cql"), "no complete run of")
    # a run folder of another dataset
    write_grid_dataset("test/gridworld/other-v0", seed=1)
    seed0 = grid_runs / GRID_DS.replace("/", "__") / "dql" / "seed0"
    one_line_error(run("ope", "--runs", str(seed0), "--dataset", "test/gridworld/other-v0"),
                   f"was trained on {GRID_DS}")
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    one_line_error(run(*base, "--algos", "dql", "--seeds", "0", "--out", str(foreign)),
                   "offbench did not write")
