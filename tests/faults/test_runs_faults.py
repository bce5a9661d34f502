"""Runs folders attacked from the outside (issue 30, "publish only what belongs"; issue 24's
archives): a tampered archive, archive members that are links or climb out, and run
files that are symlinks to private files. None is read, none is published, and each
run is listed as excluded with the reason."""

from __future__ import annotations

import hashlib
import io
import tarfile
from pathlib import Path

import pytest

from offbench.errors import DamagedDataError
from offbench.report.leaderboard import slug
from offbench.report.packing import pack_runs
from offbench.report.runs_index import scan_runs
from offbench.runs import INDEX, IndexEntry, missing_seeds, pack_bytes, read_index, write_index
from tests._cli import one_line_failure, run_subprocess
from tests._report_fixtures import DS, DS2, EXPECTED_SHA, make_run

SECRET = "AKIA-PRIVATE-CREDENTIAL-0123456789"


def _two_datasets(runs: Path) -> None:
    for did in (DS, DS2):
        for seed in range(2):
            make_run(runs, "dql", seed, [10.0, 20.0 + seed], dataset_id=did)


def _replace_archive(runs: Path, data: bytes, reindex: bool) -> Path:
    """Put ``data`` where DS's archive is; ``reindex``: the attacker edits index.json too."""
    path = runs / f"{slug(DS)}.tar.gz"
    path.write_bytes(data)
    if reindex:
        entries, _ = read_index(runs)
        entries[path.name] = IndexEntry(hashlib.sha256(data).hexdigest(), 1, 1)
        write_index(runs, entries)
    return path


def test_a_tampered_archive_is_excluded_with_the_reason_and_stops_the_sweep(tmp_path):
    runs = tmp_path / "runs"
    _two_datasets(runs)
    pack_runs(runs)
    seed0 = make_run(tmp_path / "other", "dql", 0, [10.0, 99.0])  # a better score, forged
    members = {f"{slug(DS)}/dql/seed0/{p.name}": p.read_bytes() for p in seed0.iterdir()}
    _replace_archive(runs, pack_bytes(members), reindex=False)
    index = scan_runs(runs, expected_sha=EXPECTED_SHA)
    assert {r.dataset_id for r in index.runs} == {DS2}
    (excluded,) = index.excluded
    assert excluded.path == f"{slug(DS)}/dql/seed0" and excluded.dataset_id == DS
    assert f"archive {slug(DS)}.tar.gz is not the packed one: sha256" in excluded.reason
    proc = run_subprocess("leaderboard", "build", "--runs", runs, "--out", tmp_path / "lb",
                          "--no-curves", "--no-site", "--reps", "100")
    assert proc.returncode == 1, proc.stderr  # 1: a run was excluded
    assert "not the packed one" in " ".join(proc.stdout.split())
    assert "99" not in (tmp_path / "lb" / f"{slug(DS)}.md").read_text().split("Excluded")[0]
    # the sweep's "is this run complete" never trains over (or trusts) a tampered archive
    with pytest.raises(DamagedDataError, match="not the packed one"):
        missing_seeds("dql", DS, [0, 1], runs)


def _tar(kind: str) -> bytes:
    """A tar.gz with one hostile member standing for DS's dql seed 0 config."""
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w:gz") as tar:
        name = f"{slug(DS)}/dql/seed0/config.json"
        info = tarfile.TarInfo({"dotdot": f"{slug(DS)}/../../outside/config.json",
                                "absolute": "/etc/offbench-config.json"}.get(kind, name))
        if kind in ("symlink", "hardlink"):
            info.type = tarfile.SYMTYPE if kind == "symlink" else tarfile.LNKTYPE
            info.linkname = "/etc/passwd"
            tar.addfile(info)
        else:
            data = b"{}"
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return raw.getvalue()


@pytest.mark.parametrize("kind, reason", [
    ("symlink", "is a symlink (only regular files are read)"),
    ("hardlink", "is a hard link (only regular files are read)"),
    ("dotdot", "has an unsafe name"),
    ("absolute", "has an unsafe name"),
])
def test_link_and_climbing_members_are_never_read(tmp_path, kind, reason):
    runs = tmp_path / "runs"
    _two_datasets(runs)
    pack_runs(runs)
    _replace_archive(runs, _tar(kind), reindex=True)  # sha256 and index agree
    index = scan_runs(runs, expected_sha=EXPECTED_SHA)
    assert {r.dataset_id for r in index.runs} == {DS2}
    (excluded,) = index.excluded
    assert excluded.path == f"{slug(DS)}.tar.gz" and excluded.dataset_id == DS
    assert f"archive {slug(DS)}.tar.gz is unsafe: member" in excluded.reason
    assert reason in excluded.reason
    assert not (tmp_path / "outside").exists()


def test_a_symlinked_private_file_is_never_published(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "lb"
    for seed in range(3):
        make_run(runs, "dql", seed, [10.0, 20.0 + seed])
    private = tmp_path / "private"
    private.mkdir()
    secret = (runs / slug(DS) / "dql" / "seed1" / "config.json").read_text().replace(
        '"gamma": 0.99', f'"gamma": 0.99, "token": "{SECRET}"')
    (private / "credentials.json").write_text(secret)
    config = runs / slug(DS) / "dql" / "seed1" / "config.json"
    config.unlink()
    config.symlink_to(private / "credentials.json")  # valid JSON: it would parse fine
    outside = make_run(private / "runs", "dql", 2, [10.0, 30.0])
    (outside / "config.json").write_text(secret)
    seed2 = runs / slug(DS) / "dql" / "seed2"
    for p in seed2.iterdir():
        p.unlink()
    seed2.rmdir()
    seed2.symlink_to(outside, target_is_directory=True)  # a whole run folder elsewhere
    proc = run_subprocess("leaderboard", "build", "--runs", runs, "--out", out,
                          "--no-curves", "--reps", "100")
    assert proc.returncode == 1, proc.stderr  # 1: runs were excluded
    text = " ".join(proc.stdout.split())
    assert "dql/seed1: config.json is a symlink (not followed" in text
    assert "dql/seed2: a symlinked folder (not followed)" in text
    published = [p for p in out.rglob("*") if p.is_file()]
    assert any(p.suffix == ".html" for p in published)
    assert not [p for p in published if SECRET.encode() in p.read_bytes()]
    page = (out / "site" / "datasets" / f"{slug(DS)}.html").read_text()
    assert "config.json is a symlink" in page and "a symlinked folder" in page
    # and pack refuses to archive it, in one line
    one_line_failure(run_subprocess("leaderboard", "pack", "--runs", runs),
                     "dql/seed2: a symlinked folder (not followed)")
    assert not (runs / INDEX).exists()
