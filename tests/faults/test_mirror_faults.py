"""Fault suite for mirrors and Minari interop (issue 11 items 1, 5, 8, 9, 11, 13, 18, 19),
reproduced from the outside: real `offbench` processes, crafted mirrors and files, an HTTP
mirror on 127.0.0.1, concurrent publishers, and a static server running as another user."""

from __future__ import annotations

import json
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
import pytest

from offbench.data import mirror, store
from offbench.data.minari_io import minari_root
from tests._cli import one_line_error, one_line_failure, run, run_subprocess
from tests._mirror_fixtures import (
    MirrorServer,
    closed_port,
    install_random_dataset,
    reindex,
    store_snapshot,
)

DID = "test/cartpole/random-v0"
DATA_REL = "test/cartpole/random-v0/data.h5"


def tree(path: Path) -> dict[str, bytes | None]:
    """Every path under ``path`` with file bytes (None for folders): proves nothing changed."""
    return {str(p.relative_to(path)): (None if p.is_dir() else p.read_bytes())
            for p in sorted(path.rglob("*")) if not p.is_symlink()}


@pytest.fixture
def mirror_root(tmp_path):
    """A published mirror holding DID at ``tmp_path/m/mirror``; the store is empty again."""
    install_random_dataset(DID, steps=300)
    root = mirror.publish([DID], tmp_path / "m" / "mirror")
    store.delete(DID)
    return root


def edit_index(root: Path, change) -> None:
    index = json.loads((root / "index.json").read_text())
    change(index["datasets"])
    (root / "index.json").write_text(json.dumps(index))


def part_file(name: str = "data.h5") -> Path:
    return store.offbench_home() / "downloads" / "test/cartpole/random-v0" / f"{name}.part"


# ---- item 1: nothing written or deleted outside --to, the store, MINARI_DATASETS_PATH ----


def test_publish_never_writes_outside_to(tmp_path):
    install_random_dataset(DID, steps=300)
    before = tree(tmp_path)
    proc = run_subprocess("datasets", "publish", "../../outside/x-v0", "--to", tmp_path / "m")
    one_line_failure(proc, "not a dataset id")
    assert tree(tmp_path) == before
    # a namespace folder in the mirror that links elsewhere is refused, not written through
    victim = tmp_path / "victim"
    victim.mkdir()
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "test").symlink_to(victim)
    one_line_error(run("datasets", "publish", DID, "--to", str(tmp_path / "m")), "outside")
    assert list(victim.iterdir()) == []


@pytest.mark.parametrize("case", ["path-up", "path-absolute", "file-name", "linked-folder"])
def test_download_refuses_paths_that_leave_the_mirror(mirror_root, tmp_path, case):
    # Each hostile path points at a real copy of the file, so following it would "work".
    outside = tmp_path / "victim"
    shutil.copytree(mirror_root / "test", outside / "test")
    if case == "path-up":
        edit_index(mirror_root, lambda d: d[DID]["files"]["data.h5"].update(
            path="../../victim/" + DATA_REL))
    elif case == "path-absolute":
        edit_index(mirror_root, lambda d: d[DID]["files"]["data.h5"].update(
            path=str(outside / DATA_REL)))
    elif case == "file-name":
        edit_index(mirror_root, lambda d: d[DID]["files"].update(
            {"../../evil": d[DID]["files"]["data.h5"]}))
    else:
        shutil.rmtree(mirror_root / "test")
        (mirror_root / "test").symlink_to(outside / "test")
    before = tree(outside)
    one_line_error(run("download", DID, "--remote", str(mirror_root)),
                   "not a regular file inside" if case == "linked-folder" else DID)
    assert tree(outside) == before
    assert store_snapshot() == {}


def test_download_of_an_id_with_dot_dot_touches_nothing_outside(mirror_root, tmp_path):
    hostile = "../../victimdir/y-v0"
    victim = tmp_path / "victimdir" / "y-v0"  # where the store and downloads/ would resolve it
    victim.mkdir(parents=True)
    (victim / "data.h5").write_bytes(b"precious")
    edit_index(mirror_root, lambda d: d.update({hostile: d[DID]}))
    before = tree(tmp_path / "victimdir")
    proc = run_subprocess("download", hostile, "--remote", mirror_root)
    one_line_failure(proc, "not a dataset id")
    assert tree(tmp_path / "victimdir") == before
    # listing that mirror names the bad entry instead of crashing
    one_line_error(run("datasets", "list", "--remote", str(mirror_root)), hostile)


def test_export_keeps_minari_ids_inside_minari_root(tmp_path):
    install_random_dataset(DID, steps=300)
    root = minari_root()
    proc = run_subprocess("datasets", "export", DID, "--to-minari", "--minari-id",
                          "../../escape/x-v0")
    one_line_failure(proc, "not a Minari dataset id")
    # Minari itself creates a folder for a one-letter namespace before refusing it
    one_line_error(run("datasets", "export", DID, "--to-minari", "--minari-id", "a/x-v0"),
                   "not a Minari dataset id")
    assert not (tmp_path / "escape").exists() and not (root / "a").exists()
    assert not root.exists() or tree(root) == {}
    res = run("datasets", "export", DID, "--to-minari", "--minari-id", "ab/x-v0")
    assert res.exit_code == 0, res.output
    assert not [p for p in root.rglob(".*")]  # no staging left behind
    one_line_error(run("datasets", "export", DID, "--to-minari", "--minari-id", "ab/x-v0"),
                   "already exists")


# ---- item 5: concurrent publishers into one mirror -------------------------------------


# Each child imports the CLI, says it is ready, and waits for "go": all six publishes then
# really overlap instead of being spread out by interpreter start-up.
_PUBLISHER = """
import os, sys, time
from offbench.cli import main
open(sys.argv[1] + ".ready." + str(os.getpid()), "w").close()
while not os.path.exists(sys.argv[1]):
    time.sleep(0.002)
sys.argv = ["offbench", *sys.argv[2:]]
main()
"""


def test_concurrent_publish_keeps_every_entry(tmp_path):
    ids = [f"test/race/d{i}-v0" for i in range(6)]
    for i, did in enumerate(ids):
        install_random_dataset(did, steps=60, seed=i)
    for rnd in range(2):
        root, go = tmp_path / f"mirror{rnd}", tmp_path / f"go{rnd}"
        procs = [subprocess.Popen([sys.executable, "-c", _PUBLISHER, str(go), "datasets",
                                   "publish", did, "--to", str(root)],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for did in ids]
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob(f"go{rnd}.ready.*"))) < 6 and time.monotonic() < deadline:
            time.sleep(0.01)
        go.touch()
        outs = [p.communicate(timeout=120)[0] for p in procs]
        assert [p.returncode for p in procs] == [0] * 6, outs
        index = json.loads((root / "index.json").read_text())
        assert sorted(index["datasets"]) == ids, f"round {rnd}"
        for did in ids:
            for info in index["datasets"][did]["files"].values():
                assert store.sha256_file(root / info["path"]) == info["sha256"]


# ---- item 8: content that hashes right but is hostile ----------------------------------


def test_hostile_content_with_matching_hashes_is_refused_at_install(mirror_root):
    data = mirror_root / DATA_REL
    with h5py.File(data, "r+") as f:
        f["actions"][0] = 7  # CartPole has 2 actions
        arrays = {name: f[name][()] for name in f}
    manifest = mirror_root / "test/cartpole/random-v0/manifest.json"
    m = json.loads(manifest.read_text())
    m["content_sha256"] = store._content_digest(arrays)  # as a careful attacker would
    manifest.write_text(json.dumps(m))
    reindex(mirror_root)
    proc = run_subprocess("download", DID, "--remote", mirror_root.as_uri())
    one_line_failure(proc, DID)
    assert "action" in proc.stdout + proc.stderr
    assert store_snapshot() == {}
    assert not list((store.offbench_home() / "downloads").rglob("*.part"))


def _cartpole_spec(kwargs: dict) -> str:
    return json.dumps({"id": "CartPole-v1", "entry_point": "x", "kwargs": kwargs})


@pytest.mark.parametrize("change, field", [
    ({"env_spec": _cartpole_spec({"render_mode": "human"})}, "env_spec kwargs render_mode"),
    ({"env_spec": _cartpole_spec({"gravity": 20.0})}, "env_spec kwargs 'gravity' is not an "
     "argument of CartPole-v1"),
    ({"ref_max_score": "500"}, "ref_max_score is '500', not a finite number"),
    ({"ref_min_score": float("nan")}, "ref_min_score is 'nan', not a finite number"),
])
def test_hostile_metadata_with_matching_hashes_is_refused_at_install(mirror_root, change,
                                                                     field):
    """Issue 30: a mirror of a non-standard id, every hash valid, the metadata hostile in
    both the data file and the manifest: refused in one line, nothing installed."""
    with h5py.File(mirror_root / DATA_REL, "r+") as f:
        f.attrs["metadata"] = json.dumps({**json.loads(f.attrs["metadata"]), **change})
    manifest = mirror_root / "test/cartpole/random-v0/manifest.json"
    m = json.loads(manifest.read_text())
    m["metadata"].update(change)
    manifest.write_text(json.dumps(m))
    reindex(mirror_root)
    assert store_snapshot() == {}
    proc = run_subprocess("download", DID, "--remote", mirror_root.as_uri(), timeout=120)
    one_line_failure(proc, field)
    assert f"refusing to install {DID}" in " ".join(proc.stderr.split())
    assert store_snapshot() == {} and not store.exists(DID)  # the store is as it was
    assert not list((store.offbench_home() / "downloads").rglob("*.part"))


# ---- item 9: sizes and non-regular files -----------------------------------------------


def test_http_body_longer_than_declared_is_refused(mirror_root):
    real = (mirror_root / DATA_REL).stat().st_size
    edit_index(mirror_root, lambda d: d[DID]["files"]["data.h5"].update(size=real - 100))
    with MirrorServer(mirror_root) as srv:
        proc = run_subprocess("download", DID, "--remote", srv.url)
        one_line_failure(proc, "longer than")
        # a body without a Content-Length that never ends stops one byte past the size
        edit_index(mirror_root, lambda d: d[DID]["files"]["data.h5"].update(size=real))
        srv.endless.add(DATA_REL)
        t0 = time.monotonic()
        one_line_error(run("download", DID, "--remote", srv.url), "longer than")
    assert time.monotonic() - t0 < 20
    assert not part_file().exists() and store_snapshot() == {}


@pytest.mark.parametrize("kind", ["symlink-to-dev-zero", "fifo"])
def test_local_mirror_file_that_is_not_regular_is_refused_quickly(mirror_root, kind):
    data = mirror_root / DATA_REL
    data.unlink()
    if kind == "fifo":
        os.mkfifo(data)
    else:
        data.symlink_to("/dev/zero")
    edit_index(mirror_root, lambda d: d[DID]["files"]["data.h5"].update(size=10**9))
    t0 = time.monotonic()
    if kind == "fifo":  # a real process, so a hang would be a timeout, not a stuck suite
        proc = run_subprocess("download", DID, "--remote", mirror_root.as_uri(), timeout=60)
        one_line_failure(proc, "not a regular file")
    else:
        one_line_error(run("download", DID, "--remote", mirror_root.as_uri()),
                       "not a regular file")
    assert time.monotonic() - t0 < 30
    assert not part_file().exists() or part_file().stat().st_size == 0


def test_declared_size_is_capped_and_checked_against_free_space(mirror_root, monkeypatch):
    edit_index(mirror_root, lambda d: d[DID]["files"]["data.h5"].update(size=10**13))
    proc = run_subprocess("download", DID, "--remote", mirror_root)
    one_line_failure(proc, "OFFBENCH_MAX_DOWNLOAD_BYTES")
    if shutil.disk_usage(store.offbench_home().parent).free >= 10**13:
        pytest.skip("this disk has 10 TB free; the free-space refusal cannot be provoked")
    monkeypatch.setenv("OFFBENCH_MAX_DOWNLOAD_BYTES", str(10**15))
    one_line_error(run("download", DID, "--remote", str(mirror_root)), "not enough disk space")
    assert not part_file().exists() or part_file().stat().st_size == 0


# ---- item 11: malformed mirror indexes -------------------------------------------------

MALFORMED = {
    "size-text": lambda d: d[DID]["files"]["data.h5"].update(size="big"),
    "size-null": lambda d: d[DID]["files"]["data.h5"].update(size=None),
    "size-negative": lambda d: d[DID]["files"]["data.h5"].update(size=-5),
    "size-float": lambda d: d[DID]["files"]["data.h5"].update(size=1.5),
    "size-bool": lambda d: d[DID]["files"]["data.h5"].update(size=True),
    "sha-missing": lambda d: d[DID]["files"]["data.h5"].pop("sha256"),
    "sha-short": lambda d: d[DID]["files"]["data.h5"].update(sha256="abc"),
    "sha-not-hex": lambda d: d[DID]["files"]["data.h5"].update(sha256="z" * 64),
    "file-entry-string": lambda d: d[DID]["files"].update({"data.h5": "oops"}),
    "entry-string": lambda d: d.update({DID: "oops"}),
    "files-list": lambda d: d[DID].update(files=[1, 2]),
    "no-manifest": lambda d: d[DID]["files"].pop("manifest.json"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_index_entry_is_one_line_naming_it(mirror_root, case):
    edit_index(mirror_root, MALFORMED[case])
    one_line_error(run("download", DID, "--remote", str(mirror_root)), DID)
    one_line_error(run("datasets", "list", "--remote", str(mirror_root)), DID)
    assert store_snapshot() == {}


@pytest.mark.parametrize("raw", ["{not json", "[1, 2]", '{"datasets": []}'])
def test_malformed_index_file_is_one_line(mirror_root, raw):
    (mirror_root / "index.json").write_text(raw)
    one_line_error(run("download", DID, "--remote", str(mirror_root)), "index.json")


def test_negative_size_is_not_called_a_disk_error(mirror_root):
    edit_index(mirror_root, MALFORMED["size-negative"])
    proc = run_subprocess("download", DID, "--remote", mirror_root)
    one_line_failure(proc, "size of -5")
    assert "disk" not in proc.stdout + proc.stderr


# ---- item 18: 416 on a complete .part, stale mirror staging ----------------------------


def test_416_on_a_complete_part_is_decided_by_its_checksum(mirror_root):
    real = (mirror_root / DATA_REL).read_bytes()
    # an over-declared size: the server can never send that many bytes
    edit_index(mirror_root, lambda d: d[DID]["files"]["data.h5"].update(size=len(real) + 1000))
    part = part_file()
    part.parent.mkdir(parents=True)
    with MirrorServer(mirror_root) as srv:
        part.write_bytes(bytes(len(real)))  # as long as the real file, wrong bytes
        proc = run_subprocess("download", DID, "--remote", srv.url)
        one_line_failure(proc, "sha256")
        assert not part.exists()  # never re-requested forever
        part.write_bytes(real)  # complete and right: the 416 finishes it
        res = run("download", DID, "--remote", srv.url)
        assert res.exit_code == 0, res.output
        assert (DATA_REL, f"bytes={len(real)}-") in srv.requests
    assert store.verify(DID) == []


def test_publish_removes_dead_writers_staging_only(mirror_root):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale_file = mirror_root / f".index.json.{dead.pid}.0badcafe.tmp"
    stale_data = mirror_root / "test/cartpole/random-v0" / f".data.h5.{dead.pid}.deadbeef.tmp"
    live = mirror_root / f".index.json.{os.getpid()}.12345678.tmp"
    for p in (stale_file, stale_data, live):
        p.write_bytes(b"half")
    install_random_dataset(DID, steps=300)
    proc = run_subprocess("datasets", "publish", DID, "--to", mirror_root)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not stale_file.exists() and not stale_data.exists() and live.exists()


# ---- item 19 / issue 10: a published mirror is servable by another user ----------------


def _publish_umask_022(root: Path):
    return run_subprocess("datasets", "publish", DID, "--to", root,
                          preexec_fn=lambda: os.umask(0o022))


def test_published_mirror_is_world_readable_under_umask_022(tmp_path):
    install_random_dataset(DID, steps=300)
    root = tmp_path / "m"
    proc = _publish_umask_022(root)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    paths = [root, *root.rglob("*")]
    assert len(paths) >= 6
    for p in paths:
        mode = p.lstat().st_mode & 0o777
        assert mode == (0o755 if p.is_dir() else 0o644), f"{p}: {oct(mode)}"


def _python_for_others() -> str | None:
    """An interpreter another user can run (the venv's may live under a private home)."""
    for cand in (os.path.realpath(sys.executable), "/usr/bin/python3", "/usr/local/bin/python3"):
        p = Path(cand)
        if p.is_file() and all(q.stat().st_mode & 0o001 for q in (p, *p.parents)):
            return str(p)
    return None


def _drop_to_nobody() -> None:
    pw = pwd.getpwnam("nobody")
    os.setgroups([])
    os.setgid(pw.pw_gid)
    os.setuid(pw.pw_uid)


def _wait_listening(port: int, proc: subprocess.Popen) -> None:
    for _ in range(200):
        assert proc.poll() is None, proc.stdout.read()
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError("http.server did not start")


def test_published_mirror_is_served_by_a_server_running_as_nobody():
    if os.geteuid() != 0:
        pytest.skip("needs root to start the static server as user nobody")
    try:
        pwd.getpwnam("nobody")
    except KeyError:
        pytest.skip("this system has no user nobody")
    python = _python_for_others()
    if python is None:
        pytest.skip("no Python interpreter that user nobody may run")
    install_random_dataset(DID, steps=300)
    original = store.sha256_file(store.dataset_dir(DID) / "data.h5")
    base = Path(tempfile.mkdtemp(prefix="offbench-serve-"))  # pytest's tmp is root-only
    server = None
    try:
        os.chmod(base, 0o755)
        root = base / "mirror"
        assert _publish_umask_022(root).returncode == 0
        (root / "private.txt").write_text("x")
        os.chmod(root / "private.txt", 0o600)  # what the old publish wrote: proves the user
        store.delete(DID)
        port = closed_port()
        server = subprocess.Popen(
            [python, "-m", "http.server", str(port), "--bind", "127.0.0.1", "--directory",
             str(root)], cwd=base, preexec_fn=_drop_to_nobody,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        _wait_listening(port, server)
        url = f"http://127.0.0.1:{port}"
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(f"{url}/private.txt", timeout=10)
        proc = run_subprocess("download", DID, "--remote", url)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert store.sha256_file(store.dataset_dir(DID) / "data.h5") == original
    finally:
        if server is not None:
            server.terminate()
            server.wait(timeout=10)
        shutil.rmtree(base, ignore_errors=True)


# ---- item 13: damaged Minari datasets --------------------------------------------------


def make_minari(minari_id: str) -> Path:
    """A small Minari dataset written by Minari itself; returns its HDF5 file."""
    import minari
    from minari.data_collector import EpisodeBuffer

    buffers = [EpisodeBuffer(id=i, observations=np.full((6, 2), 0.1 * i, np.float32),
                             actions=np.arange(5) % 2, rewards=[1.0] * 5,
                             terminations=[False] * 4 + [True], truncations=[False] * 5)
               for i in range(3)]
    minari.create_dataset_from_buffers(
        minari_id, buffers, observation_space=gym.spaces.Box(-1, 1, (2,), np.float32),
        action_space=gym.spaces.Discrete(2), algorithm_name="random", author="t",
        author_email="t@example.org")
    return minari_root().joinpath(*minari_id.split("/"), "data", "main_data.hdf5")


def _replace(name: str, make):
    def edit(path: Path) -> None:
        with h5py.File(path, "r+") as f:
            ep = f["episode_1"]
            old = ep[name][()]
            del ep[name]
            if make is not None:
                ep[name] = make(old)
    return edit


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


DAMAGE = {
    "truncated-file": (_truncate, "cannot be read"),
    "missing-rewards": (_replace("rewards", None), "rewards"),
    "short-observations": (_replace("observations", lambda o: o[:-2]), "observations"),
    "string-rewards": (_replace("rewards", lambda r: np.array([b"x"] * len(r))), "rewards"),
    "float-actions": (_replace("actions", lambda a: a.astype(np.float64) + 0.5), "actions"),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_damaged_minari_dataset_is_one_line_naming_why(case):
    damage, why = DAMAGE[case]
    damage(make_minari("ab/broken-v0"))
    make_minari("ab/fine-v0")
    res = run("datasets", "info", "ab/broken-v0")
    one_line_error(res, "Minari dataset ab/broken-v0 is damaged")
    assert why in " ".join(res.output.split())
    assert run("datasets", "info", "ab/fine-v0").exit_code == 0
    if case == "truncated-file":  # the same from a real process
        proc = run_subprocess("datasets", "info", "ab/broken-v0")
        one_line_failure(proc, "ab/broken-v0 is damaged")


# ---- auditor's regressions -------------------------------------------------------------


def test_list_remote_of_the_mirror_a_dataset_came_from_says_verified(mirror_root):
    """The mirror lists manifest.json too: only data.h5 is compared, so a faithful copy is
    not called different."""
    assert run("download", DID, "--remote", str(mirror_root)).exit_code == 0
    r = run("datasets", "list", "--remote", str(mirror_root), "--json")
    assert r.exit_code == 0, r.output
    assert {x["id"]: x["status"] for x in json.loads(r.output)}[DID] == "installed, verified"


@pytest.mark.parametrize("case", ["deep-json", "huge-size", "markup"])
def test_hostile_index_is_one_line_from_a_real_process(mirror_root, case):
    if case == "deep-json":
        (mirror_root / "index.json").write_text("[" * 100_000 + "]" * 100_000)
    elif case == "huge-size":
        edit_index(mirror_root, lambda d: d[DID]["files"]["data.h5"].update(size=10**40))
    else:
        edit_index(mirror_root, lambda d: d.update({"x[/]y": d[DID]}))
    proc = run_subprocess("datasets", "list", "--remote", mirror_root, timeout=60)
    one_line_failure(proc, "index.json")
    assert store_snapshot() == {}


def test_download_into_a_home_that_is_a_file_is_one_line(mirror_root, tmp_path):
    home = tmp_path / "home-file"
    home.write_text("x")
    one_line_failure(run_subprocess("download", DID, "--remote", mirror_root, home=home),
                     "is a file")
    assert home.read_text() == "x"


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "oversized"])
def test_minari_metadata_that_is_not_a_small_regular_file_neither_hangs_nor_loads(kind):
    make_minari("ab/odd-v0")
    meta = minari_root() / "ab" / "odd-v0" / "data" / "metadata.json"
    meta.unlink()
    if kind == "fifo":
        os.mkfifo(meta)
    elif kind == "dev-zero":
        meta.symlink_to("/dev/zero")
    else:
        meta.write_text('"' + "x" * (5 << 20) + '"')
    proc = run_subprocess("datasets", "info", "ab/odd-v0", timeout=60)
    one_line_failure(proc, "Minari dataset ab/odd-v0 is damaged")
    assert "metadata.json" in proc.stdout + proc.stderr


def test_unreadable_minari_folder_does_not_break_list(monkeypatch):
    make_minari("ab/fine-v0")
    make_minari("ab/locked-v0")
    locked = minari_root() / "ab" / "locked-v0"
    real_iterdir, real_is_dir = Path.iterdir, Path.is_dir

    def deny(path, inside_only):
        # A chmod-000 folder: its own stat works, reading it or anything below does not.
        if str(path).startswith(str(locked)) and not (inside_only and path == locked):
            raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(Path, "is_dir", lambda p: deny(p, True) or real_is_dir(p))
    monkeypatch.setattr(Path, "iterdir", lambda p: deny(p, False) or real_iterdir(p))
    r = run("datasets", "list", "--json")
    assert r.exit_code == 0, r.output
    assert {"ab/fine-v0", "ab/locked-v0"} <= {x["id"] for x in json.loads(r.output)}


def test_export_into_a_minari_path_that_is_a_file_is_one_line(tmp_path):
    install_random_dataset(DID, steps=300)
    blocker = tmp_path / "minari-file"
    blocker.write_text("x")
    proc = run_subprocess("datasets", "export", DID, "--to-minari", "--minari-id", "ab/x-v0",
                          env={"MINARI_DATASETS_PATH": str(blocker)})
    one_line_failure(proc, "is a file, not a folder")
    assert blocker.read_text() == "x"


@pytest.mark.parametrize("remote", ["http://[::1", "https://[zz]/", "http://127.0.0.1:abc/"])
def test_a_malformed_mirror_url_is_one_line(remote):
    one_line_error(run("datasets", "list", "--remote", remote), remote)
    one_line_error(run("download", DID, "--remote", remote), remote)
    assert store_snapshot() == {}
