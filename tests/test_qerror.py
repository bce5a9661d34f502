"""Grid-world Q error against exact Q*: the pure computation and `offbench qerror` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib import image as mpimg
from typer.testing import CliRunner

from offbench.cli import app
from offbench.data import load_dataset
from offbench.envs import GridWorldEnv
from offbench.errors import OffbenchError
from offbench.report.qerror import in_dataset_mask, q_errors, run_qerror
from tests._report_fixtures import GRID_DS, write_grid_dataset

runner = CliRunner()
TINY = {"num_updates": 60, "eval_every": 60, "eval_episodes": 1, "hidden": (16, 16),
        "batch_size": 16, "rnd_updates": 10, "rnd_hidden": (16,)}


def test_q_errors_hand_computed():
    q = np.array([[1.0, 2.0], [3.0, 4.0]])
    q_star = np.array([[0.0, 2.0], [5.0, 4.0]])
    mask = np.array([[True, False], [False, True]])
    e = q_errors(q, q_star, mask)  # Q - Q* = [[1, 0], [-2, 0]]
    assert e["total"] == 3.0 and e["total_in"] == 1.0 and e["total_out"] == 2.0
    assert e["over"] == -0.25 and e["over_in"] == 0.5 and e["over_out"] == -1.0
    assert (e["n_in"], e["n_out"]) == (2, 2)
    exact = q_errors(q_star, q_star, mask)
    assert exact["total"] == 0.0 and exact["over"] == 0.0
    everything_in = q_errors(q, q_star, np.ones_like(mask))
    assert everything_in["over_out"] is None and everything_in["total_out"] == 0.0
    with pytest.raises(ValueError):
        q_errors(q, q_star[:1], mask)


def test_in_dataset_mask_matches_the_pairs_written():
    did, mask = write_grid_dataset()
    env = GridWorldEnv()
    got = in_dataset_mask(load_dataset(did), env)
    np.testing.assert_array_equal(got, mask)
    assert 0 < got.sum() < got.size  # partial coverage: some pairs are out of the dataset


def test_qerror_tiny_budget_is_finite_and_in_out_add_up(tmp_path):
    did, mask = write_grid_dataset()
    runs, out = tmp_path / "runs", tmp_path / "lb"
    doc = run_qerror(["dql", "diql"], [0, 1], dataset_id=did, runs_dir=runs, out=out,
                     overrides=TINY)
    assert doc["pairs"] == {"in_dataset": int(mask.sum()), "out_of_dataset": int((~mask).sum()),
                            "total": mask.size}
    for row in doc["rows"]:
        assert row["num_updates"] == [60] and len(row["total"]["per_seed"]) == 2
        for key in ("total", "total_in", "total_out", "over", "over_in", "over_out"):
            assert all(np.isfinite(v) for v in row[key]["per_seed"])
        for t, i, o in zip(row["total"]["per_seed"], row["total_in"]["per_seed"],
                           row["total_out"]["per_seed"], strict=True):
            assert t == pytest.approx(i + o, abs=1e-3)
        n_in, n_out = doc["pairs"]["in_dataset"], doc["pairs"]["out_of_dataset"]
        for m, mi, mo in zip(row["over"]["per_seed"], row["over_in"]["per_seed"],
                             row["over_out"]["per_seed"], strict=True):
            assert m * (n_in + n_out) == pytest.approx(mi * n_in + mo * n_out, abs=1e-2)
    for ext in ("md", "csv", "json"):
        assert (out / f"gridworld-qerror.{ext}").stat().st_size > 200
    assert "| dql | 2 | 60 |" in (out / "gridworld-qerror.md").read_text()
    img = mpimg.imread(out / "gridworld-qerror.png")
    assert img.shape[0] >= 250 and img.shape[1] >= 1000 and img[..., :3].std() > 0.05
    # existing complete runs are reused, not retrained
    ckpt = runs / did.replace("/", "__") / "dql" / "seed0" / "checkpoint.pt"
    before = ckpt.stat().st_mtime_ns
    dql_only = {k: v for k, v in TINY.items() if not k.startswith("rnd_")}
    again = run_qerror(["dql"], [0], dataset_id=did, runs_dir=runs, out=out,
                       overrides=dql_only, figure=False)
    assert ckpt.stat().st_mtime_ns == before
    assert again["rows"][0]["total"]["per_seed"][0] == doc["rows"][0]["total"]["per_seed"][0]
    # a complete run without its checkpoint (as committed) is never silently retrained:
    # qerror says why it cannot score it, compare --run-missing keeps it as it is
    ckpt.unlink()
    summary = ckpt.with_name("summary.json")
    stamp = summary.stat().st_mtime_ns
    with pytest.raises(OffbenchError, match="no checkpoint.pt"):
        run_qerror(["dql"], [0], dataset_id=did, runs_dir=runs, out=out, overrides=dql_only)
    from offbench.report.compare import run_missing

    run_missing(runs, ["dql"], [did], [0], dql_only)
    assert summary.stat().st_mtime_ns == stamp and not ckpt.exists()


def test_qerror_refuses_what_it_cannot_score(tmp_path):
    from tests._data_fixtures import write_hand_built

    did, _ = write_grid_dataset()
    with pytest.raises(OffbenchError, match="has no Q-values"):  # by its spec, before training
        run_qerror(["bc"], [0], dataset_id=did, runs_dir=tmp_path / "r", out=tmp_path / "o")
    assert not (tmp_path / "r").exists() and not (tmp_path / "o").exists()
    other = write_hand_built("test/hand/cart-v0")
    with pytest.raises(OffbenchError):
        run_qerror(["dql"], [0], dataset_id=other, runs_dir=tmp_path, out=tmp_path)
    with pytest.raises(OffbenchError, match="not an option"):
        run_qerror(["dql"], [0], dataset_id=did, runs_dir=tmp_path, out=tmp_path,
                   overrides={"no_such_option": 1})


def test_cli_qerror_json(tmp_path):
    write_grid_dataset()
    args = ["qerror", "--algo", "dql", "--seeds", "0", "--dataset", GRID_DS, "--steps", "30",
            "--eval-every", "30", "--eval-episodes", "1", "--set", "hidden=16",
            "--set", "batch_size=16", "--runs", str(tmp_path / "r"), "--out", str(tmp_path / "o"),
            "--no-figure"]
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["rows"][0]["algo"] == "dql" and np.isfinite(doc["rows"][0]["total"]["mean"])
    res = runner.invoke(app, args)
    assert res.exit_code == 0 and "Q error on" in res.output
    res = runner.invoke(app, ["qerror", "--algo", "bc", "--dataset", GRID_DS])
    assert res.exit_code == 2 and "has no Q-values" in res.output
