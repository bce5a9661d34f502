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
from offbench.report import qerror
from offbench.report.qerror import in_dataset_mask, q_errors, qerror_basename, run_qerror
from tests._report_fixtures import GRID_DS, make_run, write_grid_dataset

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
    base = out / qerror_basename(did)
    for ext in ("md", "csv", "json"):
        assert base.with_name(f"{base.name}.{ext}").stat().st_size > 200
    text = base.with_name(f"{base.name}.md").read_text()
    assert "| dql | 2 | 60 |" in text and "Against Q_bc" in text and "1385.5" in text
    img = mpimg.imread(base.with_name(f"{base.name}.png"))
    assert img.shape[0] >= 250 and img.shape[1] >= 1000 and img[..., :3].std() > 0.05
    stem = did.replace("/", "__")
    for name in (f"{stem}-coverage.png", f"{stem}-policy.png"):
        img = mpimg.imread(out / name)
        assert img.shape[0] >= 200 and img[..., :3].std() > 0.05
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

    run_missing(runs, ["dql", "diql"], [did], [0], dql_only)  # diql seed 0 is complete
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
        run_qerror(["dql"], [0], dataset_id=did, runs_dir=tmp_path, out=tmp_path / "o",
                   overrides={"no_such_option": 1})


def test_cli_qerror_json(tmp_path):
    write_grid_dataset()
    args = ["qerror", "--algos", "dql", "--seeds", "0", "--dataset", GRID_DS, "--steps", "30",
            "--eval-every", "30", "--eval-episodes", "1", "--set", "hidden=16",
            "--set", "batch_size=16", "--runs", str(tmp_path / "r"), "--out", str(tmp_path / "o"),
            "--no-figure"]
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["rows"][0]["algo"] == "dql" and np.isfinite(doc["rows"][0]["total"]["mean"])
    res = runner.invoke(app, args)
    assert res.exit_code == 0 and "Q error on" in res.output
    res = runner.invoke(app, ["qerror", "--algos", "bc", "--dataset", GRID_DS])
    assert res.exit_code == 2 and "has no Q-values" in res.output


def test_cli_qerror_bad_inputs_are_one_line_and_exit_2(tmp_path):
    from tests._cli import one_line_error
    from tests._data_fixtures import write_hand_built

    write_grid_dataset()
    other = write_hand_built("test/hand/cart-v0", env_id="CartPole-v1")
    r, o = str(tmp_path / "r"), str(tmp_path / "o")
    cases = [
        (["--algos", "nosuchalgo", "--dataset", GRID_DS], "nosuchalgo"),
        (["--algos", "dql", "--dataset", other], "not a grid world"),
        (["--algos", "dql", "--dataset", GRID_DS, "--no-train"], "no complete run of dql"),
    ]
    for args, pattern in cases:
        res = runner.invoke(app, ["qerror", *args, "--seeds", "0", "--runs", r, "--out", o])
        one_line_error(res, pattern)
    assert not (tmp_path / "r").exists()


# A 1 x 3 corridor S . G at gamma 0.5, small enough to work out by hand.
CORRIDOR = {"layout": ["S.G"], "gamma": 0.5}
HAND_Q = np.array([[-2.0, -1.0, -1.5, -1.0], [-1.0, -2.0, -2.0, 0.0]])  # states 0, 1; U D L R


class HandAgent:
    def q_values(self, obs):
        return HAND_Q


def test_qerror_v2_on_a_hand_built_q_table_gives_hand_computed_numbers(tmp_path, monkeypatch):
    from offbench.collect.recorder import EpisodeRecorder
    from offbench.data import store
    from offbench.envs import GRIDWORLD_ID
    env = GridWorldEnv(**CORRIDOR)
    rec = EpisodeRecorder()
    for s, a, s2 in [(0, 3, 1), (1, 2, 0)]:  # the support: (0, right) and (1, left)
        rec.reset(env.state_to_obs(s))
        rec.step(a, -1.0, env.state_to_obs(s2), False, True)
    spec = json.dumps({"id": GRIDWORLD_ID, "kwargs": CORRIDOR})
    did = "test/corridor/hand-v0"
    store.write_dataset(did, rec.arrays(), observation_space=env.observation_space,
                        action_space=env.action_space,
                        metadata={"env_id": GRIDWORLD_ID, "env_spec": spec})
    make_run(tmp_path / "r", "dql", 0, [-1.0], dataset_id=did)  # files the reader accepts
    monkeypatch.setattr(qerror, "load_agent", lambda *a: HandAgent())
    monkeypatch.setattr(qerror, "load_checkpoint",
                        lambda *a: {"config": {"gamma": 0.5}, "update": 7})
    doc = run_qerror(["dql"], [0], dataset_id=did, runs_dir=tmp_path / "r", out=tmp_path / "o",
                     train=False)
    # Q* = [[-1.75, -1.75, -1.75, -1.5], [-1.5, -1.5, -1.75, -1]]; Q - Q* =
    # [[-.25, .75, .25, .5], [.5, -.5, -.25, 1]]; in-data pairs (0, R) = .5 and (1, L) = -.25
    # Q_bc: no in-data route to G, V_bc = -1 / (1 - .5) = -2 everywhere, so Q_bc = -2 but
    # (1, R) = -1 (it enters G); Q - Q_bc = [[0, 1, .5, 1], [1, 0, 0, 1]]
    want = {"total": 4.0, "total_in": 0.75, "total_out": 3.25, "over": 0.25,
            "over_in": 0.125, "over_out": 1.75 / 6, "bc_total": 4.5, "bc_total_in": 1.0,
            "bc_total_out": 3.5, "bc_over": 0.5625, "bc_over_in": 0.5, "bc_over_out": 3.5 / 6}
    row = doc["rows"][0]
    for key, value in want.items():
        assert row[key]["per_seed"] == [pytest.approx(value, abs=1e-4)], key
    # greedy: state 0 takes down (first of the tied maxima), which bumps the border at once
    assert row["greedy_outcome"] == ["wall"] and row["reaches_goal"] == 0
    assert row["greedy_return"] == [-1.0]
    assert doc["references"]["support_optimal_return"] == -100.0
    assert doc["references"]["optimal_return"] == -2.0 and doc["pairs"]["in_dataset"] == 2
