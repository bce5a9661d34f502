"""Mistakes that used to be accepted silently (issue 25): each is refused before any work,
exit 2, with one line naming the problem and the fix."""

from __future__ import annotations

from pathlib import Path

import pytest

import offbench
from offbench.data import store
from offbench.errors import InvalidInputError
from tests._cli import one_line_error, run
from tests._data_fixtures import write_hand_built
from tests._report_fixtures import DS, make_board

CART = "offbench/cartpole/dqlrnd-v0"
PROTOCOL = f"""\
algos = ["dql", "diql"]
datasets = ["{CART}"]
seeds = "0-1"

[settings]
num_updates = 200
"""


@pytest.fixture
def runs(tmp_path):
    make_board(tmp_path / "runs")
    return tmp_path / "runs"


@pytest.mark.parametrize("algos, named", [
    ("dql,dql", "--algos names dql twice; name each algorithm once, e.g. --algos dql,diql"),
    ("dql, diql,dql", "--algos names dql twice"),
    # one method under both of its spellings: the same runs folder
    ("mypkg.agents:New,mypkg.agents.New", "names mypkg.agents:New and mypkg.agents.New twice"),
])
def test_compare_refuses_an_algorithm_named_twice(runs, algos, named):
    one_line_error(run("compare", "--algos", algos, "--runs", str(runs), "--datasets", DS), named)
    # --run-missing would train it twice: refused before anything is trained
    one_line_error(run("compare", "--algos", algos, "--runs", str(runs), "--datasets", DS,
                       "--run-missing"), "twice")
    assert not list(runs.glob("*/mypkg*"))


def test_compare_run_missing_needs_a_dataset_and_the_help_says_so(runs):
    one_line_error(run("compare", "--algos", "dql,cql", "--runs", str(runs), "--run-missing"),
                   "--run-missing needs --datasets: name the dataset(s) to train on, e.g. "
                   "--datasets offbench/cartpole/dqlrnd-v0")
    text = " ".join(run("compare", "--help").output.split())
    assert "(needs --datasets: the datasets to train on)" in text.replace("│ ", "").replace(
        " │", "")


@pytest.mark.parametrize("args, named", [
    (["--set", "seed=5"], "seed=5 cannot be set as an option: each run's seed comes from "
                          "--seeds (seeds= in Python, seeds in a protocol file); drop it and "
                          "pass --seeds 5"),
    (["--seeds", "0-1", "--set", "seed=0"], "drop it and pass --seeds 0"),
    (["--set", "hidden="], "--set hidden= is empty: give comma-separated integers like "
                           "256,256, or --set hidden=none for no layers"),
    (["--set", "hidden=64,,64"], "--set hidden=64,,64: expected comma-separated integers"),
    (["--set", "hidden=64,"], "--set hidden=64,: expected comma-separated integers"),
    (["--set", "rnd_hidden="], "unknown option 'rnd_hidden' for DQL"),
    (["--eval-episodes", "100000"], "--eval-episodes must be an integer from 1 to 10000, "
                                    "got 100000"),
    (["--eval-episodes", "0"], "--eval-episodes must be an integer from 1 to 10000, got 0"),
    (["--set", "eval_episodes=10001"], "--eval-episodes must be an integer from 1 to 10000"),
])
def test_eval_refuses_silent_options(args, named, tmp_path):
    one_line_error(run("eval", "--algo", "dql", *args, "--out", str(tmp_path), "--quiet"), named)
    assert not list(tmp_path.iterdir())  # refused before any run folder


def test_an_empty_width_list_is_refused_and_none_asks_for_no_layers(tmp_path):
    one_line_error(run("eval", "--algo", "diql", "--set", "rnd_hidden=", "--out", str(tmp_path)),
                   "--set rnd_hidden= is empty: give comma-separated integers like")
    # a linear network (the by-hand loss tests use one) is asked for by name
    from offbench.agents import get_algo, make_config

    config = make_config(get_algo("diql"), {"hidden": "none", "rnd_hidden": "NONE"})
    assert config.hidden == () and config.rnd_hidden == ()
    assert make_config(get_algo("dql"), {"hidden": ()}).hidden == ()


def test_list_options_shows_each_options_bounds():
    text = " ".join(run("eval", "--algo", "dql", "--list-options").output.split())
    for bound in ("an integer from 1 to 10000", "at most 16", "set per run by --seeds"):
        assert bound in text.replace("│ ", "").replace(" │", ""), text


@pytest.mark.usefixtures("without_plugins")
def test_eval_suggests_as_sweep_does(tmp_path):
    one_line_error(run("eval", "--algo", "DIQL", "--out", str(tmp_path)),
                   "unknown algorithm 'DIQL'. Did you mean 'diql'?")
    did = write_hand_built("t/cartpole/random-v0")
    one_line_error(run("eval", "--algo", "dql", "--dataset", "t/cartpole/random",
                       "--out", str(tmp_path)),
                   "'t/cartpole/random' is not a dataset id (it does not end in name-vN)")
    one_line_error(run("eval", "--algo", "dql", "--dataset", "t/cartpole/random",
                       "--out", str(tmp_path)), f"Did you mean '{did}'?")
    # nothing close: the plain refusal, no made-up suggestion
    res = run("eval", "--algo", "dql", "--dataset", "zz", "--out", str(tmp_path))
    one_line_error(res, "'zz' is not a dataset id")
    assert "Did you mean" not in res.output
    # the same suggestions in sweep
    path = tmp_path / "protocol.toml"
    path.write_text(PROTOCOL)
    one_line_error(run("sweep", "--protocol", str(path), "--algos", "DIQL", "--dry-run"),
                   "Did you mean 'diql'?")


def _protocol(tmp_path: Path) -> str:
    path = tmp_path / "protocol.toml"
    path.write_text(PROTOCOL)
    return str(path)


@pytest.mark.parametrize("args, named", [
    (["--set", "seed=5"], "seed=5 cannot be set as an option"),
    (["--set", "hidden="], "--set hidden= is empty"),
    (["--set", "eval_episodes=100000"], "--eval-episodes must be an integer from 1 to 10000"),
    (["--set", "lr=abc"], "--set lr=abc: expected a float like 0.0003"),
    (["--algos", ""], "--algos '' names nothing; give at least one, or leave --algos out"),
    (["--datasets", ","], "--datasets ',' names nothing"),
    (["--seeds", ""], "--seeds '': use a range like 0-4"),
])
def test_sweep_refuses_bad_options_before_any_cell(tmp_path, args, named):
    path = _protocol(tmp_path)
    one_line_error(run("sweep", "--protocol", path, *args, "--dry-run"), named)
    one_line_error(run("sweep", "--protocol", path, *args, "--no-tables", "--quiet"), named)
    assert not (tmp_path / "runs").exists()  # nothing trained


def test_a_protocol_files_seed_setting_is_refused(tmp_path):
    path = tmp_path / "protocol.toml"
    path.write_text(PROTOCOL + "seed = 3\n")
    one_line_error(run("sweep", "--protocol", str(path), "--dry-run"),
                   "seed=3 cannot be set as an option")


def test_the_python_api_refuses_a_seed_option(tmp_path):
    with pytest.raises(InvalidInputError, match="seed=3 cannot be set as an option"):
        offbench.fit("dql", seeds=[0], seed=3, out=tmp_path)


def test_collect_refuses_a_discrete_observation_env():
    res = run("collect", "--env", "FrozenLake-v1", "--id", "t/frozen/random-v0", "--steps", "50")
    one_line_error(res, "FrozenLake-v1 has observation space Discrete(16), a state index; "
                        "offbench collects Box observations only")
    one_line_error(res, "(gymnasium.wrappers.FlattenObservation does)")
    assert not store.exists("t/frozen/random-v0")
