"""`offbench compare` on synthetic runs (and, with --run-missing, on tiny real ones)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from offbench.cli import app
from offbench.errors import OffbenchError
from offbench.report.compare import compare, render_markdown
from tests._report_fixtures import (
    DS,
    EXPECTED_SHA,
    GRID_DS,
    make_board,
    make_run,
    write_grid_dataset,
)

runner = CliRunner()


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "runs"
    make_board(root)
    return root


def _pair(doc, dataset_id=DS):
    return next(d for d in doc["datasets"] if d["dataset_id"] == dataset_id)["pairs"][0]


def test_probability_and_difference_on_synthetic_runs(runs):
    doc = compare(runs, ["dql", "diql"], expected_sha=EXPECTED_SHA)
    d = next(d for d in doc["datasets"] if d["dataset_id"] == DS)
    assert d["score"] == "normalized"
    rows = {r["algo"]: r for r in d["rows"]}
    assert rows["dql"]["per_seed"] == [10.0, 20.0, 30.0, 40.0, 50.0]
    assert rows["diql"]["per_seed"] == [25.0, 35.0, 45.0, 55.0, 95.0]
    p = _pair(doc)
    # dql's 30 beats 25; 40 beats 25, 35; 50 beats 25, 35, 45: 6 of 25 pairs
    assert (p["a"], p["b"], p["p_a_beats_b"]) == ("dql", "diql", 0.24)
    assert p["diff_mean"] == pytest.approx(30.0 - 51.0)
    assert p["diff_ci"][0] < -21.0 < p["diff_ci"][1]
    # only DS has reference scores and both algorithms: the average is over one dataset
    assert doc["overall"] == [{"a": "dql", "b": "diql", "p_a_beats_b": 0.24, "datasets": 1}]
    # the run on another dataset version and the incomplete one are listed, not used
    assert {e["path"].split("/")[-1] for e in d["excluded"]} == {"seed5", "seed7"}
    # diql has no runs on the second dataset: shown as such, no pair there
    d2 = next(d for d in doc["datasets"] if d["dataset_id"] != DS)
    assert {r["algo"]: r["n_seeds"] for r in d2["rows"]} == {"dql": 2, "diql": 0}
    assert d2["pairs"] == []
    md = render_markdown(doc)
    assert "| dql vs diql | 0.24 | -21.0 [" in md and "| diql | 0 | no runs | |" in md


def test_external_module_class_algorithm(runs):
    for seed, ret in enumerate([180.0, 190.0, 200.0]):
        make_run(runs, "mypkg.agents:NewMethod", seed, [0.0, 0.0, ret])  # diql's protocol
    doc = compare(runs, ["mypkg.agents:NewMethod", "diql"], datasets=[DS],
                  expected_sha=EXPECTED_SHA)
    p = _pair(doc)
    # 90, 95, 100 against 25, 35, 45, 55, 95: 90 beats 4; 95 beats 4 and ties 1; 100 beats 5
    assert p["p_a_beats_b"] == pytest.approx((4 + 4.5 + 5) / 15)
    assert (runs / "test__synth__cart-v0" / "mypkg.agents.NewMethod" / "seed0").is_dir()


def test_unknown_algorithms_are_one_clear_error(runs):
    with pytest.raises(OffbenchError, match="Did you mean 'diql'"):
        compare(runs, ["diqll", "iqll"], expected_sha=EXPECTED_SHA)
    with pytest.raises(OffbenchError, match="at least two"):
        compare(runs, ["dql"])


def test_cli_table_json_and_markdown(runs):
    res = runner.invoke(app, ["compare", "--algos", "dql,diql", "--runs", str(runs),
                              "--datasets", DS])
    # two runs of the board are left out (unfinished, other data): listed, and exit 1
    assert res.exit_code == 1, res.output
    assert "P(A > B)" in res.output and "0.24" in res.output and "excluded" in res.output
    assert "2 run(s) excluded" in res.stderr
    res = runner.invoke(app, ["compare", "--algos", "dql,diql", "--runs", str(runs), "--json"])
    assert res.exit_code == 1 and json.loads(res.stdout)["algos"] == ["dql", "diql"]
    res = runner.invoke(app, ["compare", "--algos", "dql,diql", "--runs", str(runs),
                              "--markdown"])
    assert res.exit_code == 1 and res.stdout.startswith("## `")
    res = runner.invoke(app, ["compare", "--algos", "nope,zilch", "--runs", str(runs)])
    assert res.exit_code == 2 and "no complete runs" in res.output


def test_cli_run_missing_trains_then_compares(tmp_path):
    """A method named by module:Class (as an external one is) is trained and compared."""
    write_grid_dataset()
    root = tmp_path / "runs"
    args = ["compare", "--algos", "offbench.agents.dql:DQL,bc", "--datasets", GRID_DS, "--runs", str(root),
            "--run-missing", "--seeds", "0-1", "--steps", "20", "--eval-every", "20",
            "--eval-episodes", "1", "--set", "hidden=16", "--set", "batch_size=16", "--json"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)["datasets"][0]
    assert [r["n_seeds"] for r in d["rows"]] == [2, 2]
    assert 0.0 <= d["pairs"][0]["p_a_beats_b"] <= 1.0
    assert (root / "test__gridworld__partial-v0" / "bc" / "seed1" / "summary.json").exists()
    assert (root / "test__gridworld__partial-v0" / "offbench.agents.dql.DQL" / "seed0").is_dir()
    assert d["pairs"][0]["a"] == "offbench.agents.dql:DQL"
