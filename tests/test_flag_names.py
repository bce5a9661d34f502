"""Flag names are the same across commands: ``--algos`` / ``--datasets`` where a command
takes several, ``--algo`` / ``--dataset`` where it takes one, ``--steps`` for the budget.
An old spelling fails as click fails an unknown option: exit 2, naming the new one."""

from __future__ import annotations

import json

import pytest

from tests._cli import run
from tests._report_fixtures import DS, DS2, make_board


@pytest.mark.parametrize("args, old, new", [
    (["qerror", "--algo", "dql"], "--algo", "--algos"),
    (["compare", "--algos", "dql,diql", "--dataset", DS], "--dataset", "--datasets"),
    (["leaderboard", "build", "--dataset", DS], "--dataset", "--datasets"),
    (["submit", "--algo", "ddqn", "--updates", "50"], "--updates", "--steps"),
])
def test_an_old_flag_spelling_is_refused_naming_the_new_one(tmp_path, monkeypatch, args, old,
                                                            new):
    monkeypatch.chdir(tmp_path)
    res = run(*args)
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    [line] = [x for x in res.output.splitlines() if "No such option" in x]
    assert f"No such option: {old} " in line and new in line
    assert list(tmp_path.iterdir()) == []  # refused before anything was written


def test_compare_datasets_takes_a_comma_list_or_repeats(tmp_path):
    runs = tmp_path / "runs"
    make_board(runs)
    docs = [json.loads(run("compare", "--algos", "dql,diql", "--runs", str(runs), "--json",
                           *flags).stdout)
            for flags in (["--datasets", f"{DS},{DS2}"], ["--datasets", DS, "--datasets", DS2])]
    assert docs[0] == docs[1]
    assert [d["dataset_id"] for d in docs[0]["datasets"]] == [DS, DS2]
    one = json.loads(run("compare", "--algos", "dql,diql", "--runs", str(runs), "--json",
                         "--datasets", DS2).stdout)
    assert [d["dataset_id"] for d in one["datasets"]] == [DS2]


def test_every_protocol_setting_has_one_flag_and_fixes_spell_it():
    import dataclasses

    from offbench.flags import FLAGS, flag_for
    from offbench.runs import spelled
    from offbench.train import RunProtocol

    assert set(FLAGS) == {f.name for f in dataclasses.fields(RunProtocol)}
    assert spelled("num_updates", 300) == "--steps 300"
    assert spelled("log_every", 50) == "--set log_every=50"
    assert spelled("hidden", (64, 64)) == "--set hidden=64,64"
    # a command without --precision (compare --run-missing, qerror) asks for it with --set
    assert flag_for("precision") == "--precision"
    assert flag_for("precision", ("--steps",)) == "--set precision"
