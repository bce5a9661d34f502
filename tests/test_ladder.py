"""The budget ladder and sensitivity study: their math on hand-made numbers, the pieces,
and one tiny study end to end that resumes without retraining."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from offbench.errors import InvalidInputError
from offbench.report.ladder import (
    Ladder,
    choose_budgets,
    family_of,
    kendall_tau,
    ladder_markdown,
    ladder_tables,
    level_of,
    ranking,
    sensitivity,
    swaps,
)
from offbench.report.study import (
    Variant,
    parse_piece,
    parse_variants,
    piece_cells,
    recorded_calibration,
    score_at,
)
from tests._scripts import load_script

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def test_kendall_tau_b_on_hand_counted_pairs():
    assert kendall_tau([1, 2, 3, 4, 5], [10, 20, 30, 40, 50]) == 1.0
    assert kendall_tau([1, 2, 3], [3, 2, 1]) == -1.0
    # one of the ten pairs discordant: (9 - 1) / 10
    assert kendall_tau([1, 2, 3, 4, 5], [2, 1, 3, 4, 5]) == pytest.approx(0.8)
    # a tie on one side only: 5 concordant, 1 tied in x: 5 / sqrt(6 * 5)
    assert kendall_tau([1, 2, 3, 3], [1, 2, 3, 4]) == pytest.approx(5 / math.sqrt(30))
    # tied on both sides: counted for neither; the rest concordant
    assert kendall_tau([1, 1, 2], [5, 5, 9]) == 1.0
    assert math.isnan(kendall_tau([4, 4, 4], [1, 2, 3]))  # orders nothing


def test_kendall_tau_matches_scipy_on_random_ties():
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, y = rng.integers(0, 4, 7), rng.integers(0, 4, 7)
        want = scipy_stats.kendalltau(x, y).statistic
        got = kendall_tau(list(x), list(y))
        assert (math.isnan(want) and math.isnan(got)) or got == pytest.approx(want)


def test_ranking_and_swaps():
    a = {"dql": 3.0, "cql": 2.0, "iql": 2.0, "bc": 1.0}
    assert ranking(a) == ["dql", "cql", "iql", "bc"]  # a tie keeps the given order
    b = {"dql": 1.0, "cql": 2.0, "iql": 5.0, "bc": 0.0}
    # dql/cql and dql/iql flip; cql/iql were tied at a: not a swap
    assert swaps(a, b) == ["dql/cql", "dql/iql"]
    assert swaps(a, a) == []


def test_families_and_levels_from_the_dataset_id():
    assert family_of("offbench/mountaincar/dqlrnd-v0") == "classic"
    assert family_of("offbench/lunarlander/medium-v0") == "box2d"
    assert family_of("offbench/gridworld/partial-v1") == "gridworld"
    assert family_of("offbench/minigrid-fourrooms/random-v0") == "minigrid"
    assert level_of("offbench/gridworld/partial-rowcol-v1") == "partial-rowcol"
    assert level_of("offbench/cartpole/medium-v0") == "medium"


CP, MC, GW = ("offbench/cartpole/medium-v0", "offbench/mountaincar/medium-v0",
              "offbench/gridworld/partial-v1")


def _ladder() -> Ladder:
    """Two seeds x two budgets. At 10k a > b > c on every dataset; at 100k CartPole has
    b first, MountainCar and the grid world keep the order."""
    s = {"a": {CP: [[90, 10], [80, 20]], MC: [[50, 50], [70, 60]], GW: [[9, 9], [9, 9]]},
         "b": {CP: [[60, 90], [70, 100]], MC: [[40, 45], [30, 35]], GW: [[5, 5], [5, 5]]},
         "c": {CP: [[10, 0], [20, 0]], MC: [[0, 5], [10, 15]], GW: [[1, 1], [1, 1]]}}
    return Ladder((10_000, 100_000), {v: {d: np.asarray(x, dtype=float) for d, x in per.items()}
                                      for v, per in s.items()})


def test_ladder_tables_iqm_tau_and_swaps_per_dataset_level_and_family():
    doc = ladder_tables(_ladder())
    assert doc["scores"]["b"][MC] == [[40.0, 45.0], [30.0, 35.0]]  # (seeds, points)
    cp = doc["per_dataset"][CP]
    # two seeds: the IQM of two values is their mean
    assert cp["iqm"] == {"a": [85.0, 15.0], "b": [65.0, 95.0], "c": [15.0, 0.0]}
    assert cp["ranking"] == {"10000": ["a", "b", "c"], "100000": ["b", "a", "c"]}
    assert cp["swaps"]["10000"] == ["a/b"] and cp["tau"]["10000"] == 0.333
    assert cp["tau"]["100000"] == 1.0 and cp["swaps"]["100000"] == []
    # the medium level pools CartPole and MountainCar: IQM of a's four scores at 10k
    # (90, 80, 50, 70 -> the middle two, 70 and 80) is 75
    medium = doc["per_level"]["medium"]
    assert medium["datasets"] == [CP, MC] and medium["iqm"]["a"][0] == 75.0
    classic = doc["per_family"]["classic"]
    assert classic["iqm"]["a"] == [75.0, 35.0] and classic["iqm"]["b"] == [50.0, 67.5]
    assert classic["ranking"]["100000"] == ["b", "a", "c"] and classic["tau"]["10000"] == \
        0.333
    assert doc["per_family"]["gridworld"]["tau"]["10000"] == 1.0
    md = ladder_markdown(doc)
    assert "## Environment family: classic" in md and "| a | 75.0 | 35.0 |" in md
    assert "at 10,000: a > b > c; tau = 0.33; swaps: a/b (1)" in md


TAUS = {"classic": {10_000: 0.6, 30_000: 0.8, 100_000: 1.0},
        "gridworld": {10_000: 1.0, 30_000: 1.0, 100_000: 1.0}}


def _cost(budgets: dict[str, int]) -> float:
    return budgets["classic"] * 3.0 + budgets["gridworld"] * 1.0  # seconds


def test_budget_rule_takes_the_smallest_agreeing_budget_under_the_cap():
    rule = choose_budgets(TAUS, _cost, cap_s=200_000)
    assert rule["budgets"] == {"classic": 30_000, "gridworld": 10_000}
    assert rule["within_cap"] and rule["budget_dependent"] == []
    assert rule["estimated_wall_s"] == 100_000


def test_over_the_cap_the_best_agreeing_assignment_that_fits_and_what_it_costs():
    rule = choose_budgets(TAUS, _cost, cap_s=50_000)
    assert rule["budgets"] == {"classic": 10_000, "gridworld": 10_000}  # 40,000 s
    assert rule["budget_dependent"] == ["classic"] and rule["within_cap"]
    rule = choose_budgets(TAUS, _cost, cap_s=1_000)  # nothing fits: the cheapest, flagged
    assert rule["budgets"] == {"classic": 10_000, "gridworld": 10_000}
    assert not rule["within_cap"] and rule["rule"].startswith("nothing fits")
    # a ranking that orders nothing (tau n/a) never counts as agreeing
    rule = choose_budgets({"x": {1: None, 2: 1.0}}, lambda b: 0.0, None)
    assert rule["budgets"] == {"x": 2}


def test_sensitivity_table_and_the_selection_rule():
    scores = {"cql[a=1]": {CP: np.array([10.0, 20.0]), MC: np.array([30.0, 40.0])},
              "cql[a=3]": {CP: np.array([50.0, 50.0]), MC: np.array([0.0, 0.0])},
              "iql[t=0.7]": {CP: np.array([5.0])}, "iql[t=0.9]": {CP: np.array([5.0])}}
    grid = {"cql": [("cql[a=1]", "a", "1"), ("cql[a=3]", "a", "3")],
            "iql": [("iql[t=0.7]", "t", "0.7"), ("iql[t=0.9]", "t", "0.9")]}
    table = sensitivity(scores, grid, {("cql", "a"): "1", ("iql", "t"): "0.9"})
    cql = table["cql"]["a"]
    assert [r["mean"] for r in cql["rows"]] == [25.0, 25.0]  # equal means: the default
    assert cql["selected"] == "1" and cql["spread"] == 0.0
    assert cql["rows"][1]["per_dataset"] == {CP: 50.0, MC: 0.0}
    assert table["iql"]["t"]["selected"] == "0.9"  # a tie keeps the default, not the first
    scores["cql[a=3]"][MC] = np.array([10.0, 10.0])
    assert sensitivity(scores, grid)["cql"]["a"]["selected"] == "3"


def test_score_at_a_point_or_the_last_three():
    evals = [{"update": u, "normalized": float(u // 100)} for u in (100, 200, 300, 400)]
    assert score_at(evals, 300, 100, "point") == 3.0
    assert score_at(evals, 400, 100, "last3") == 3.0  # (2 + 3 + 4) / 3
    assert score_at(evals, 100, 100, "last3") == 1.0  # only one evaluation so far
    assert math.isnan(score_at(evals, 500, 100, "point"))


def test_variants_pieces_and_their_refusals():
    vs = parse_variants("dql, diql:alpha=zero,diql:alpha=one+alpha_norm=dataset")
    assert [v.label for v in vs] == ["dql", "diql[alpha=zero]",
                                     "diql[alpha=one,alpha_norm=dataset]"]
    assert vs[0] == Variant("dql") and vs[1].grid == "alpha=zero"
    for bad in ("dql,dql", "diql:alpha", ""):
        with pytest.raises(InvalidInputError):
            parse_variants(bad)
    assert parse_piece("2/5") == (2, 5) and parse_piece(None) is None
    for bad in ("0/3", "4/3", "x/3", "3"):
        with pytest.raises(InvalidInputError, match="--piece"):
            parse_piece(bad)
    cells = list(range(10))
    pieces = [piece_cells(cells, (i, 4)) for i in range(1, 5)]
    assert sum(pieces, []) == cells and [len(p) for p in pieces] == [2, 3, 3, 2]


def test_rates_from_recorded_runs_are_their_medians():
    rec = {"algo": "dql", "num_updates": 1000, "eval_every": 500, "eval_episodes": 10,
           "stacked_seeds": 5}
    records = [{**rec, "train_time_s": t, "eval_time_s": 2.0, "wall_time_s": t + 3.0}
               for t in (10.0, 20.0, 90.0)] + [{"algo": "dql", "train_time_s": 1.0}]  # damaged
    cal = recorded_calibration(records, ["dql"])
    assert cal.update_s["dql"] == pytest.approx(20.0 / 5000)  # per seed-update, stacked 5
    assert cal.eval_s["dql"] == pytest.approx(2.0 / (2 * 10 * 5))  # per episode per seed
    assert cal.fixed_s["dql"] == pytest.approx(1.0)
    with pytest.raises(InvalidInputError, match="no recorded runs of bcq"):
        recorded_calibration(records, ["dql", "bcq"])


TINY = """\
runs = "unused"
algos = ["dql"]
datasets = ["offbench/cartpole/dqlrnd-v0"]
seeds = "0"

[settings]
eval_episodes = 2
hidden = "32,32"
batch_size = 32
rnd_updates = 20
rnd_hidden = "16"

[[group]]
datasets = ["offbench/gridworld/random-v0"]
settings = { eval_episodes = 1, target_update = "polyak" }
"""


def _script(name: str):
    return load_script(name)


@pytest.mark.slow
def test_tiny_ladder_end_to_end_resumes_without_retraining(tmp_path, capsys):
    proto = tmp_path / "protocol.toml"
    proto.write_text(TINY)
    runs, out = tmp_path / "scratch" / "runs", tmp_path / "ladder"
    args = ["--protocol", str(proto), "--runs", str(runs), "--out", str(out),
            "--algos", "dql,diql:alpha=zero", "--datasets",
            "offbench/cartpole/dqlrnd-v0,offbench/gridworld/random-v0", "--seeds", "0",
            "--steps", "300", "--eval-every", "100", "--points", "100,300", "--workers", "1",
            "--no-cost"]
    ladder = _script("budget_ladder")
    assert ladder.main([*args, "--piece", "1/2"]) == 0  # the first dataset's two cells
    assert "2 of 4 cells complete" in capsys.readouterr().out and not out.exists()
    assert ladder.main(args) == 0  # the rest; the first piece's runs are kept
    assert "trained 2 cell(s), kept 2" in capsys.readouterr().out
    summaries = sorted(tmp_path.glob("scratch/*/*/*/seed0/summary.json"))
    assert len(summaries) == 4 and any("runs@alpha=zero" in str(p) for p in summaries)
    before = {p: p.read_bytes() for p in summaries}
    doc = json.loads((out / "ladder.json").read_text())
    assert doc["variants"] == ["dql", "diql[alpha=zero]"] and doc["missing"] == []
    assert set(doc["per_family"]) == {"classic", "gridworld"} and doc["rule"]["budgets"]
    assert (out / "ladder.md").read_text().startswith("# Budget ladder")
    assert ladder.main(args) == 0  # a rerun trains nothing and rewrites no run
    assert "trained 0 cell(s), kept 4" in capsys.readouterr().out
    assert {p: p.read_bytes() for p in summaries} == before
    assert ladder.main([*args, "--dry-run", "--pieces", "2"]) == 0
    assert "all 4 cells complete" in capsys.readouterr().out


@pytest.mark.slow
def test_tiny_sensitivity_trains_the_default_once_and_applies_the_rule(tmp_path, capsys):
    proto = tmp_path / "protocol.toml"
    proto.write_text(TINY)
    runs, out = tmp_path / "scratch" / "runs", tmp_path / "sens"
    sens = _script("sensitivity")
    assert sens.main(["--protocol", str(proto), "--runs", str(runs), "--out", str(out),
                      "--grid", "cql:cql_alpha=0.5|1.0,diql:alpha_norm=batch|dataset",
                      "--datasets", "offbench/gridworld/random-v0", "--seeds", "0",
                      "--steps", "200", "--eval-every", "100", "--workers", "1"]) == 0
    # cql's default (1.0) and diql's (batch) are the plain algorithms, in the main folder
    trained = sorted(str(p.relative_to(tmp_path / "scratch")).split("/")[0] + "/" + p.parts[-3]
                     for p in tmp_path.glob("scratch/*/*/*/seed0/summary.json"))
    assert trained == ["runs/cql", "runs/diql", "runs@alpha_norm=dataset/diql",
                       "runs@cql_alpha=0.5/cql"]
    doc = json.loads((out / "sensitivity.json").read_text())
    cql = doc["table"]["cql"]["cql_alpha"]
    assert [r["value"] for r in cql["rows"]] == ["0.5", "1.0"] and cql["default"] == "1.0"
    best = max(cql["rows"], key=lambda r: (r["mean"], r["value"] == "1.0"))
    assert cql["selected"] == best["value"]
    assert "| cql | cql_alpha | 1.0 |" in capsys.readouterr().out
