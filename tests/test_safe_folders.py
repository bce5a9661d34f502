"""Safe folders: report commands read and write the default runs folder, and a committed
leaderboard (a folder holding COMMITTED.md) is written only when --out names it.

Each test works in a temp folder laid out like a clone: ``leaderboards/`` (marked, with
committed runs) beside the user's ``runs/``; commands run as real processes from there.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from offbench.errors import OffbenchError
from offbench.report.folders import MARKER, committed_root, mark_committed, tables_folder
from offbench.report.leaderboard import slug
from offbench.runs import run_path
from tests._cli import one_line_failure, run_subprocess
from tests._report_fixtures import DS, GRID_DS, make_board, make_run, write_grid_dataset

TINY = ["--seeds", "0", "--steps", "20", "--eval-every", "20", "--eval-episodes", "1",
        "--set", "hidden=16", "--set", "batch_size=16"]


def _snapshot(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def clone(tmp_path):
    """A clone-like folder: a committed leaderboard and the user's own runs."""
    committed = tmp_path / "leaderboards"
    make_board(committed / "runs")
    mark_committed(committed)
    (committed / "README.md").write_text("committed summary\n")
    for seed, final in enumerate([150.0, 160.0, 170.0]):  # the user's runs: other scores
        make_run(tmp_path / "runs", "dql", seed, [0.0, 0.0, final])
        make_run(tmp_path / "runs", "diql", seed, [0.0, 0.0, final + 20.0])
    return tmp_path, _snapshot(committed)


def _cli(cwd, *args, **kw):
    return run_subprocess(*args, cwd=cwd, **kw)


def test_leaderboard_build_defaults_read_runs_and_write_beside_them(clone):
    cwd, before = clone
    proc = _cli(cwd, "leaderboard", "build", "--no-curves", "--no-site")
    assert proc.returncode == 0, proc.stderr
    assert "into runs/leaderboard/" in proc.stdout
    doc = json.loads((cwd / "runs" / "leaderboard" / f"{slug(DS)}.json").read_text())
    assert {r["algo"]: r["final"]["per_seed"] for r in doc["rows"]} == {
        "diql": [85.0, 90.0, 95.0], "dql": [75.0, 80.0, 85.0]}  # the user's runs
    assert _snapshot(cwd / "leaderboards") == before


def test_a_default_out_inside_the_committed_leaderboard_is_refused(clone):
    cwd, before = clone
    proc = _cli(cwd, "leaderboard", "build", "--runs", "leaderboards/runs", "--no-curves", "--no-site")
    one_line_failure(proc, "--out defaults to leaderboards/runs/leaderboard, inside the "
                           "committed leaderboard")
    assert "--out" in proc.stderr + proc.stdout
    assert _snapshot(cwd / "leaderboards") == before
    assert not (cwd / "leaderboards" / "runs" / "leaderboard").exists()


def test_naming_the_committed_folder_rewrites_it_and_keeps_the_marker(clone):
    cwd, before = clone
    proc = _cli(cwd, "leaderboard", "build", "--runs", "leaderboards/runs", "--out",
                "leaderboards", "--no-curves", "--no-site")
    assert proc.returncode == 1, proc.stderr  # the board's unfinished run is listed: exit 1
    assert "run(s) excluded" in proc.stderr
    after = _snapshot(cwd / "leaderboards")
    assert after["README.md"] != before["README.md"] and after[MARKER] == before[MARKER]
    assert f"{slug(DS)}.md" in after


def test_compare_reads_the_default_runs_folder(clone):
    cwd, before = clone
    proc = _cli(cwd, "compare", "--algos", "dql,diql", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["runs"] == "runs"
    rows = {r["algo"]: r["per_seed"] for r in doc["datasets"][0]["rows"]}
    assert rows == {"dql": [75.0, 80.0, 85.0], "diql": [85.0, 90.0, 95.0]}
    assert _snapshot(cwd / "leaderboards") == before


def test_run_missing_never_trains_into_the_committed_runs(clone):
    cwd, before = clone
    write_grid_dataset()
    proc = _cli(cwd, "compare", "--algos", "dql,bc", "--runs", "leaderboards/runs",
                "--run-missing", "--datasets", GRID_DS, *TINY)
    one_line_failure(proc, "would train dql seed 0 and more into leaderboards/runs, inside "
                           "the committed leaderboard")
    assert _snapshot(cwd / "leaderboards") == before


def test_qerror_works_on_a_fresh_clone_and_writes_nothing_committed(clone):
    cwd, before = clone
    write_grid_dataset()
    proc = _cli(cwd, "qerror", "--algos", "dql", "--dataset", GRID_DS, "--no-figure",
                "--no-maps", *TINY)
    assert proc.returncode == 0, proc.stderr
    assert (run_path(cwd / "runs", GRID_DS, "dql", 0) / "checkpoint.pt").exists()
    assert (cwd / "runs" / "leaderboard" / f"{slug(GRID_DS)}-qerror.md").exists()
    assert "runs/leaderboard/" in proc.stdout
    assert _snapshot(cwd / "leaderboards") == before


@pytest.mark.slow
def test_qerror_on_committed_runs_says_why_and_never_suggests_deleting_them(clone):
    from offbench.data import load_dataset

    cwd, before = clone
    write_grid_dataset()
    sha = load_dataset(GRID_DS).sha256
    make_run(cwd / "leaderboards" / "runs", "dql", 0, [-100.0], dataset_id=GRID_DS, sha=sha,
             eval_every=20, eval_episodes=1)  # committed: complete, no checkpoint
    before = _snapshot(cwd / "leaderboards")
    base = ["qerror", "--dataset", GRID_DS, "--runs", "leaderboards/runs", "--no-figure",
            "--no-maps", *TINY]
    proc = _cli(cwd, *base, "--algos", "dql")  # tables would default into the committed folder
    one_line_failure(proc, "--out defaults to leaderboards/runs/leaderboard")
    proc = _cli(cwd, *base, "--algos", "dql", "--out", "mine")
    one_line_failure(proc, "committed runs")
    text = proc.stdout + proc.stderr
    assert "keep no checkpoint.pt" in text and "drop --runs" in text and "delete" not in text
    proc = _cli(cwd, *base, "--algos", "cql", "--out", "mine")
    one_line_failure(proc, "would train cql seed 0 into leaderboards/runs")
    assert _snapshot(cwd / "leaderboards") == before


@pytest.mark.slow
def test_help_defaults_and_examples_are_safe_to_paste():
    for command in (["leaderboard", "build"], ["compare"], ["qerror"]):
        text = " ".join(run_subprocess(*command, "--help", env={"COLUMNS": "200"}).stdout.split())
        assert "[default: runs]" in text, command
        assert "leaderboards/runs]" not in text and "[default: leaderboards]" not in text
    text = " ".join(run_subprocess("leaderboard", "build", "--help",
                                   env={"COLUMNS": "200"}).stdout.split())
    assert "`offbench leaderboard build` (runs/ into runs/leaderboard/)" in text


def test_the_marker_protects_every_folder_below_it(tmp_path):
    board = tmp_path / "repo" / "leaderboards"
    assert committed_root(board / "runs") is None
    mark_committed(board)
    assert committed_root(board / "runs" / "x" / "y") == board.absolute()
    assert committed_root(tmp_path / "repo") is None
    assert tables_folder(tmp_path / "runs", None) == tmp_path / "runs" / "leaderboard"
    assert tables_folder(board / "runs", board) == board  # named: asked for
    with pytest.raises(Exception, match="inside the committed leaderboard"):
        tables_folder(board / "runs", None)


def test_a_marker_appearing_while_the_folder_is_checked_is_not_foreign(tmp_path, monkeypatch):
    """Two builds into one new folder: the other one's marker can land between the
    "is it marked?" check and the listing; it must not read as the user's file."""
    from offbench.report import folders

    (tmp_path / folders.OWNED).write_text(folders.OWNED_TEXT)
    real = Path.is_file
    monkeypatch.setattr(Path, "is_file",
                        lambda p: False if p.name == folders.OWNED else real(p))
    folders.check_owned(tmp_path)  # no refusal
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(OffbenchError, match=r"holds files offbench did not write \(notes.txt\)"):
        folders.check_owned(tmp_path)
