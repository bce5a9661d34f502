"""Report commands and agent options attacked from the outside (issue 11, items 6, 15, 16, 17).

- 6: leaderboards of ids that differ only after a dot must not overwrite each other;
- 15: unbounded report inputs (``--reps 10^9``) are refused in one line, exit 2;
- 16: bad ``eval --set`` values are refused in one line before any training;
- 17: an unwritable or full destination gives one line, and nothing half-written.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

from tests._cli import one_line_error, one_line_failure, run, run_subprocess
from tests._report_fixtures import make_run

DOTTED = ("lab/cp-1.5m-v0", "lab/cp-1.9m-v0")
TABLE_EXTS = ("md", "csv", "json", "png")


def _board(root: Path, ids=DOTTED) -> Path:
    runs = root / "runs"
    for k, did in enumerate(ids):
        for seed in range(2):
            make_run(runs, "dql", seed, [10.0 * (k + 1), 20.0 * (k + 1) + seed], dataset_id=did)
    return runs


def _links(markdown: str) -> list[str]:
    return re.findall(r"\]\(([^)]+)\)", markdown)


def test_dotted_ids_get_one_leaderboard_each_and_every_link_resolves(tmp_path):
    runs, out = _board(tmp_path), tmp_path / "lb"
    proc = run_subprocess("leaderboard", "build", "--runs", runs, "--out", out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    stems = {"lab__cp-1.5m-v0", "lab__cp-1.9m-v0"}
    for stem in stems:
        for ext in TABLE_EXTS:
            assert (out / f"{stem}.{ext}").is_file(), f"{stem}.{ext} missing"
    assert {p.name.rsplit(".", 1)[0] for p in out.glob("lab__*")} == stems
    readme = (out / "README.md").read_text()
    targets = _links(readme)
    assert {f"{s}.md" for s in stems} <= set(targets)
    for name in targets:
        if not name.endswith("/"):
            assert (out / name).is_file(), f"README links to missing {name}"
    for stem in stems:
        md = (out / f"{stem}.md").read_text()
        assert f"![learning curves]({stem}.png)" in md
        for name in _links(md):  # the png and the runs' config folder
            assert (out / name).exists(), f"{stem}.md links to missing {name}"
    # each table holds its own dataset, not the other's
    assert '"dataset_id": "lab/cp-1.5m-v0"' in (out / "lab__cp-1.5m-v0.json").read_text()
    assert '"dataset_id": "lab/cp-1.9m-v0"' in (out / "lab__cp-1.9m-v0.json").read_text()


@pytest.mark.parametrize("reps", ["1000000000", "100001", "10", "0", "-5"])
def test_leaderboard_reps_is_bounded(tmp_path, reps):
    runs, out = _board(tmp_path, ids=DOTTED[:1]), tmp_path / "lb"
    one_line_error(run("leaderboard", "build", "--runs", str(runs), "--out", str(out),
                       "--reps", reps), "--reps must be from 100 to 100000")
    assert not out.exists()  # refused before anything is read or written


def test_huge_reps_fails_fast_as_a_real_process(tmp_path):
    runs, out = _board(tmp_path, ids=DOTTED[:1]), tmp_path / "lb"
    proc = run_subprocess("leaderboard", "build", "--runs", runs, "--out", out,
                          "--reps", 10**9, timeout=60)
    one_line_failure(proc, "--reps must be from 100 to 100000")


@pytest.mark.parametrize("window", ["0", "1000000000"])
def test_leaderboard_window_is_bounded(tmp_path, window):
    runs = _board(tmp_path, ids=DOTTED[:1])
    one_line_error(run("leaderboard", "build", "--runs", str(runs), "--out",
                       str(tmp_path / "lb"), "--window", window), "--window must be")


def test_qerror_seed_range_is_bounded(tmp_path):
    one_line_error(run("qerror", "--algos", "dql", "--seeds", "0-100000", "--runs",
                       str(tmp_path / "r"), "--out", str(tmp_path / "o")), "seeds")
    assert not (tmp_path / "r").exists() and not (tmp_path / "o").exists()


BAD_SETS = [
    ("dql", "lr=abc", "--set lr=abc: expected a float"),
    ("dql", "lr=nan", "lr must be a finite number >= 0"),
    ("dql", "hidden=-4", "hidden must be comma-separated integers from 1"),
    ("dql", "hidden=0", "hidden must be comma-separated integers from 1"),
    ("dql", "batch_size=-3", "batch_size must be an integer from 1 to 65536"),
    ("dql", "batch_size=0", "batch_size must be an integer from 1 to 65536"),
    ("dql", "batch_size=1000000000", "batch_size must be an integer from 1 to 65536"),
    ("dql", "target_every=0", "target_every must be a positive integer"),
    ("dql", "device=foo", "device=foo: not a torch device"),
    ("dql", "device=cuda", "no CUDA"),
    ("iql", "expectile=2", "expectile must be a number in (0, 1)"),
    ("diql", "expectile=2", "expectile must be a number in (0, 1)"),
    ("cql", "gamma=1.5", "gamma must be a number in [0, 1]"),
    ("bc", "threads=0", "threads must be an integer from 1"),
]


@pytest.mark.parametrize("algo, setting, message", BAD_SETS,
                         ids=[f"{a}-{s}" for a, s, _ in BAD_SETS])
def test_bad_set_values_fail_in_one_line_before_training(tmp_path, algo, setting, message):
    if setting.startswith("device=cuda") and torch.cuda.is_available():
        pytest.skip("this machine has CUDA, so device=cuda is valid here")
    out = tmp_path / "runs"
    res = run("eval", "--algo", algo, "--seeds", "0", "--set", setting, "--steps", "10",
              "--eval-every", "10", "--eval-episodes", "1", "--out", str(out), "--quiet")
    one_line_error(res, message)
    assert not list(out.rglob("seed*")), "a run folder was made before the options were checked"


def test_bad_set_value_as_a_real_process(tmp_path):
    proc = run_subprocess("eval", "--algo", "iql", "--seeds", "0", "--set", "expectile=2",
                          "--steps", "10", "--out", tmp_path / "runs", timeout=120)
    one_line_failure(proc, "expectile must be a number in (0, 1)")
    assert not list((tmp_path / "runs").rglob("seed*"))


def _a_file(tmp_path: Path) -> Path:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where a folder should be\n")
    return blocker


def test_leaderboard_out_through_a_file_is_one_line(tmp_path):
    runs = _board(tmp_path, ids=DOTTED[:1])
    one_line_error(run("leaderboard", "build", "--runs", str(runs), "--out",
                       str(_a_file(tmp_path) / "lb")), "not-a-folder")


def test_qerror_unwritable_out_fails_before_training(tmp_path):
    from tests._report_fixtures import write_grid_dataset

    did, _ = write_grid_dataset()
    res = run("qerror", "--algos", "dql", "--seeds", "0", "--dataset", did, "--steps", "10",
              "--runs", str(tmp_path / "r"), "--out", str(_a_file(tmp_path) / "o"))
    one_line_error(res, "not-a-folder")
    assert not (tmp_path / "r").exists(), "trained although the tables could not be written"


def test_compare_on_a_file_instead_of_runs_is_one_line(tmp_path):
    one_line_error(run("compare", "--algos", "dql,iql", "--runs", str(_a_file(tmp_path))),
                   "no runs folder")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through chmod 555")
def test_leaderboard_read_only_out_is_one_line(tmp_path):
    runs, out = _board(tmp_path, ids=DOTTED[:1]), tmp_path / "lb"
    out.mkdir()
    out.chmod(0o555)
    try:
        proc = run_subprocess("leaderboard", "build", "--runs", runs, "--out", out)
        one_line_failure(proc, "Permission denied")
        assert not list(out.iterdir())
    finally:
        out.chmod(0o755)


def _mount_tmpfs(mnt: Path, options: str) -> None:
    mnt.mkdir()
    if shutil.which("mount") is None or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(mnt)],
            capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here")


@pytest.fixture
def full_disk(tmp_path):
    """A tiny tmpfs filled to the brim (needs mount rights; skipped without them)."""
    mnt = tmp_path / "full"
    _mount_tmpfs(mnt, "size=256k")
    try:
        (mnt / "lb").mkdir()
        fd = os.open(mnt / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while os.write(fd, b"\0" * 4096):
                pass
        except OSError:
            pass
        finally:
            os.close(fd)
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.fixture
def read_only_mount(tmp_path):
    """A read-only tmpfs: EROFS even for root (needs mount rights; skipped without them)."""
    mnt = tmp_path / "ro"
    _mount_tmpfs(mnt, "ro,size=64k")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.parametrize("command", ["leaderboard", "qerror"])
def test_read_only_destination_is_one_line(tmp_path, read_only_mount, command):
    runs = _board(tmp_path, ids=DOTTED[:1])
    if command == "leaderboard":
        args = ["leaderboard", "build", "--runs", runs, "--out", read_only_mount / "lb"]
    else:
        args = ["qerror", "--algos", "dql", "--seeds", "0", "--runs", tmp_path / "r2",
                "--out", read_only_mount / "lb"]
    one_line_failure(run_subprocess(*args), "Read-only file system")
    assert not (tmp_path / "r2").exists()  # qerror refused before training


def test_leaderboard_on_a_full_disk_is_one_line_and_leaves_nothing_half_written(
        tmp_path, full_disk):
    runs, out = _board(tmp_path, ids=DOTTED[:1]), full_disk / "lb"
    proc = run_subprocess("leaderboard", "build", "--runs", runs, "--out", out, "--no-curves")
    one_line_failure(proc, "No space left on device")
    left = [p.name for p in out.iterdir() if p.name != ".lock"]
    assert left == [], left
