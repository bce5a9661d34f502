"""``offbench leaderboard pack`` (issue 24, "generated output packed"): each dataset's run
folders become one deterministic archive listed in ``index.json``, and every reader
(tables, site, the sweep's plan, compare) reads the archives as it read the folders."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from offbench.report.compare import compare
from offbench.report.leaderboard import build_leaderboards, slug
from offbench.report.packing import pack_runs
from offbench.report.runs_index import scan_runs
from offbench.report.site import build_site
from offbench.runs import INDEX, missing_seeds, parse_archive
from tests._cli import one_line_failure, run_subprocess
from tests._report_fixtures import DS, DS2, EXPECTED_SHA, make_board, make_run

REPS = 200


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _archives(runs: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(runs.glob("*.tar.gz"))} | {
        INDEX: (runs / INDEX).read_bytes()}


@pytest.mark.slow
def test_pack_is_deterministic_and_leaves_only_incomplete_runs(tmp_path):
    make_board(tmp_path / "a")
    make_board(tmp_path / "b")  # the same runs, written later: other mtimes and inodes
    proc = run_subprocess("leaderboard", "pack", "--runs", tmp_path / "a")
    assert proc.returncode == 0, proc.stderr
    assert "packed 13 run(s)" in " ".join(proc.stdout.split())
    pack_runs(tmp_path / "b")
    packed = _archives(tmp_path / "a")
    assert packed == _archives(tmp_path / "b")
    assert set(packed) == {f"{slug(DS)}.tar.gz", f"{slug(DS2)}.tar.gz", INDEX}
    index = json.loads(packed[INDEX])["archives"]
    assert index[f"{slug(DS)}.tar.gz"]["runs"] == 11  # 2 x 5 seeds + the other-data run
    assert index[f"{slug(DS)}.tar.gz"]["members"] == 44
    runs = parse_archive(packed[f"{slug(DS)}.tar.gz"], slug(DS))
    assert sorted(runs[f"{slug(DS)}/dql/seed3"]) == [
        "config.json", "evals.jsonl", "metrics.jsonl", "summary.json"]
    # the incomplete run stays a folder (a sweep finishes it); nothing else does
    left = sorted(p.relative_to(tmp_path / "a").as_posix()
                  for p in (tmp_path / "a").rglob("*") if p.is_dir())
    assert left == [slug(DS), f"{slug(DS)}/dql", f"{slug(DS)}/dql/seed5"]
    again = run_subprocess("leaderboard", "pack", "--runs", tmp_path / "a")
    assert again.returncode == 0 and "nothing new to pack" in again.stdout
    assert _archives(tmp_path / "a") == packed


def test_archived_files_are_the_folders_bytes(tmp_path):
    runs = tmp_path / "runs"
    make_run(runs, "dql", 3, [1.0, 2.0])
    before = _tree(runs)
    pack_runs(runs)
    members = parse_archive((runs / f"{slug(DS)}.tar.gz").read_bytes(), slug(DS))
    assert {f"{rel}/{n}": b for rel, files in members.items() for n, b in files.items()} == before


def _board_and_site(root: Path) -> dict[str, bytes]:
    build_leaderboards(root / "runs", root / "lb", expected_sha=EXPECTED_SHA, reps=REPS)
    build_site(root / "runs", root / "lb", expected_sha=EXPECTED_SHA, reps=REPS, cards=[])
    return _tree(root / "lb")


def test_build_over_archives_is_byte_identical_to_build_over_folders(tmp_path):
    make_board(tmp_path / "folders" / "runs")
    shutil.copytree(tmp_path / "folders" / "runs", tmp_path / "packed" / "runs")
    pack_runs(tmp_path / "packed" / "runs")
    plain, packed = _board_and_site(tmp_path / "folders"), _board_and_site(tmp_path / "packed")
    assert plain == packed
    assert {f"{slug(DS)}.md", f"{slug(DS)}.png", "README.md"} <= set(plain)
    # the runs' configs on their dataset's page, built from the parsed configs, linked per seed
    page = plain[f"site/datasets/{slug(DS)}.html"].decode()
    assert 'href="#dql-seed3"' in page
    assert 'id="dql-seed3"' in page and "&quot;gamma&quot;: 0.99" in page
    assert not any(name.startswith("site/runs/") for name in plain)
    # compare reads the archives as it reads the folders (the same numbers, paths, exclusions)
    both = [compare(tmp_path / k / "runs", ["dql", "diql"], expected_sha=EXPECTED_SHA,
                    reps=REPS) for k in ("folders", "packed")]
    assert [dict(c, runs=None) for c in both[:1]] == [dict(both[1], runs=None)]
    assert both[0]["datasets"][0]["excluded"]  # the incomplete and the other-data runs


def test_new_run_folders_beside_an_archive_are_read_and_merged(tmp_path):
    runs = tmp_path / "runs"
    for seed in range(2):
        make_run(runs, "dql", seed, [10.0, 20.0 + seed])
    pack_runs(runs)
    make_run(runs, "cql", 0, [5.0, 6.0])  # what a sweep writes beside the archive
    assert [r.path.relative_to(runs).as_posix() for r in scan_runs(
        runs, expected_sha=EXPECTED_SHA).runs] == [
        f"{slug(DS)}/cql/seed0", f"{slug(DS)}/dql/seed0", f"{slug(DS)}/dql/seed1"]
    assert missing_seeds("dql", DS, [0, 1, 2], runs) == [2]  # the sweep's "complete" check
    result = pack_runs(runs)
    assert [(w["new_runs"], w["runs"]) for w in result["written"]] == [(1, 3)]
    assert not (runs / slug(DS)).exists()
    assert len(scan_runs(runs, expected_sha=EXPECTED_SHA).runs) == 3


def test_a_run_both_archived_and_a_folder_is_refused(tmp_path):
    runs = tmp_path / "runs"
    make_run(runs, "dql", 0, [10.0, 20.0])
    pack_runs(runs)
    make_run(runs, "dql", 0, [10.0, 90.0])  # the same run again, as a folder
    index = scan_runs(runs, expected_sha=EXPECTED_SHA)
    assert not index.runs
    assert [e.reason for e in index.excluded] == [
        f"{slug(DS)}/dql/seed0 is both in {slug(DS)}.tar.gz and a folder; delete one of "
        "them (offbench leaderboard pack merges only new runs)"] * 2
    before = _archives(runs)
    one_line_failure(run_subprocess("leaderboard", "pack", "--runs", runs),
                     f"{slug(DS)}/dql/seed0 is both in {slug(DS)}.tar.gz and a folder")
    assert _archives(runs) == before and (runs / slug(DS) / "dql" / "seed0").is_dir()


@pytest.mark.slow
def test_pack_refuses_checkpoints_and_stray_files_unless_told(tmp_path):
    runs = tmp_path / "runs"
    d = make_run(runs, "dql", 0, [10.0, 20.0])
    (d / "checkpoint.pt").write_bytes(b"weights")
    one_line_failure(run_subprocess("leaderboard", "pack", "--runs", runs),
                     "holds checkpoint.pt, which an archive does not keep")
    assert not list(runs.glob("*.tar.gz")) and (d / "checkpoint.pt").exists()
    (d / "notes.txt").write_text("mine")
    one_line_failure(run_subprocess("leaderboard", "pack", "--runs", runs,
                                    "--drop-checkpoints"), "holds notes.txt")
    (d / "notes.txt").unlink()
    proc = run_subprocess("leaderboard", "pack", "--runs", runs, "--drop-checkpoints")
    assert proc.returncode == 0 and "deleted 1 checkpoint(s)" in proc.stdout
    one_line_failure(run_subprocess("leaderboard", "pack", "--runs", tmp_path / "none"),
                     "no runs folder at")
