"""Fault suite for the store (issue 11: items 1, 2, 8, 10, 11, 17, 18, 19).

Each test reproduces an attack or a damaged store from the outside: crafted files in
the store or in a ``file://`` mirror, then the CLI, often as a real process with a
timeout (a hang fails the test instead of blocking the suite).
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys

import h5py
import numpy as np
import pytest

from offbench.data import store
from offbench.errors import DamagedDataError, InvalidInputError
from tests._cli import one_line_error, one_line_failure, run, run_subprocess
from tests._data_fixtures import (
    hand_built_arrays,
    plant_in_mirror,
    plant_in_store,
    valid_metadata,
    write_flat_h5,
    write_hand_built,
)

CP = ("collect", "--env", "CartPole-v1", "--steps", "300", "--quiet")


# ---- item 1: ids with '..' never reach the filesystem ------------------------------


def test_collect_with_dotdot_id_writes_nothing_outside(tmp_path):
    home = tmp_path / "home"
    p = run_subprocess(*CP, "--id", "../../outside/x-v0", home=home, timeout=60)
    one_line_failure(p, "not a dataset id")
    assert not (tmp_path / "outside").exists()
    assert sorted(os.listdir(tmp_path)) == (["home"] if home.exists() else [])


def test_delete_with_dotdot_id_refuses_and_deletes_nothing(tmp_path):
    home = tmp_path / "a" / "b"
    victim = tmp_path / "a" / "projects" / "thesis-v2"
    victim.mkdir(parents=True)
    (victim / "notes.txt").write_text("years of work")
    p = run_subprocess("datasets", "delete", "../../projects/thesis-v2", home=home, timeout=60)
    one_line_failure(p, "not a dataset id")
    assert (victim / "notes.txt").read_text() == "years of work"


@pytest.mark.parametrize(
    "bad", ["../x-v0", "a/../../x-v0", "/etc/x-v0", "a//x-v0", "a/./x-v0", "a\\b/x-v0",
            "a/.hidden/x-v0", "x\x00y-v0", "a/" * 10 + "x-v0", "n" * 300 + "-v0", "a/x-v01",
            "a__b/c-v0", "a/b__c-v0"],
)
def test_parse_id_refuses_unsafe_ids(bad):
    from offbench.data.ids import parse_id

    with pytest.raises(InvalidInputError, match="not a dataset id"):
        parse_id(bad)


@pytest.mark.parametrize(
    "good", ["x-v0", "offbench/cartpole/random-v0", "lab/cp-1.5m-v0", "D4RL/door/human-v2",
             "a_b/c.d/e-f-v12"],
)
def test_parse_id_keeps_accepting_ordinary_ids(good):
    from offbench.data.ids import parse_id

    assert str(parse_id(good)) == good


def test_symlinked_namespace_pointing_outside_is_refused(tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    store.datasets_root().mkdir(parents=True)
    (store.datasets_root() / "lab").symlink_to(outside)
    with pytest.raises(InvalidInputError, match="outside"):
        write_hand_built("lab/x-v0")
    assert list(outside.iterdir()) == []


def test_install_never_replaces_a_folder_without_manifest():
    folder = store.dataset_dir("p/notes-v1")
    folder.mkdir(parents=True)
    (folder / "notes.txt").write_text("mine")
    p = run_subprocess(*CP, "--id", "p/notes-v1", timeout=90)
    one_line_failure(p, "holds no valid dataset")
    assert (folder / "notes.txt").read_text() == "mine"
    one_line_error(run("datasets", "delete", "p/notes-v1"), "--force")
    assert (folder / "notes.txt").exists()


# ---- item 2: an immutable version is never silently replaced -----------------------


@pytest.mark.parametrize("damage", ["empty", "garbled", "list", "unreadable"])
def test_damaged_manifest_is_reported_and_blocks_collect(damage, monkeypatch):
    did = "lab/w-v0"
    write_hand_built(did)
    folder = store.dataset_dir(did)
    data_before = (folder / "data.h5").read_bytes()
    manifest = folder / "manifest.json"
    if damage == "unreadable":  # root ignores chmod, so make it unreadable another way
        manifest.unlink()
        os.mkfifo(manifest)
    else:
        manifest.write_text({"empty": "", "garbled": '{"id": "lab/w-', "list": "[1]"}[damage])
    r = run("datasets", "verify")
    assert r.exit_code == 1, r.output
    assert f"DAMAGED {did}" in r.output and "no datasets installed" not in r.output
    if damage == "empty":  # the reproduction of the issue, as a real process
        p = run_subprocess(*CP, "--seed", "7", "--id", did, timeout=90)
        one_line_failure(p, "holds no valid dataset")
    else:
        one_line_error(run(*CP, "--seed", "7", "--id", did), "holds no valid dataset")
    assert (folder / "data.h5").read_bytes() == data_before


# ---- item 8: one strict content checker, at install and at load --------------------


def _base(path, arrays=None, meta=None, hook=None, did="evil/x-v0"):
    a = hand_built_arrays() if arrays is None else arrays
    write_flat_h5(path, a, valid_metadata(did) if meta is None else meta, hook)


def _with(**changes):
    def build(path, did="evil/x-v0"):
        arrays = hand_built_arrays()
        for name, fn in changes.items():
            arrays[name] = fn(arrays[name])
        _base(path, arrays, did=did)

    return build


def _set(i, v, dtype=None):
    def fn(a):
        a = a.astype(dtype) if dtype else a.copy()
        a[i] = v
        return a

    return fn


def _meta_build(**changes):
    def build(path, did="evil/x-v0"):
        meta = {**valid_metadata(did), **changes}
        _base(path, meta=meta, did=did)

    return build


def _spec_build(kwargs):
    """CartPole metadata whose env_spec carries ``kwargs``."""
    return _meta_build(env_spec=json.dumps({"id": "CartPole-v1", "kwargs": kwargs}))


def _external_link(path, did="evil/x-v0"):
    other = path.parent.parent / "other.h5"
    with h5py.File(other, "w") as f:
        f["rewards"] = np.ones(6, np.float32)
    arrays = hand_built_arrays()
    del arrays["rewards"]

    def hook(f):
        f["rewards"] = h5py.ExternalLink(str(other), "/rewards")

    _base(path, arrays, hook=hook, did=did)


def _soft_link(path, did="evil/x-v0"):
    arrays = hand_built_arrays()
    del arrays["truncations"]

    def hook(f):
        f["truncations"] = h5py.SoftLink("/terminations")

    _base(path, arrays, hook=hook, did=did)


def external_raw_file(path):
    return path.parent.parent / "outside.raw"


def _external_raw(path, did="evil/x-v0"):
    raw = external_raw_file(path)
    np.ones(6, np.float32).tofile(raw)
    arrays = hand_built_arrays()
    del arrays["rewards"]

    def hook(f):
        f.create_dataset("rewards", shape=(6,), dtype="f4", external=[(str(raw), 0, 24)])

    _base(path, arrays, hook=hook, did=did)


def _virtual(path, did="evil/x-v0"):
    other = path.parent.parent / "source.h5"
    with h5py.File(other, "w") as f:
        f["r"] = np.ones(6, np.float32)
    arrays = hand_built_arrays()
    del arrays["rewards"]

    def hook(f):
        layout = h5py.VirtualLayout(shape=(6,), dtype="f4")
        layout[:] = h5py.VirtualSource(str(other), "r", shape=(6,))
        f.create_virtual_dataset("rewards", layout)

    _base(path, arrays, hook=hook, did=did)


def _bomb(path, did="evil/x-v0"):
    arrays = hand_built_arrays()
    del arrays["observations"]

    def hook(f):  # 160 GB declared, nothing written: a tiny file
        f.create_dataset("observations", shape=(20_000_000_000, 2), dtype="f4",
                         chunks=(65536, 2), compression="gzip")

    _base(path, arrays, hook=hook, did=did)


def _missing(path, did="evil/x-v0"):
    arrays = hand_built_arrays()
    del arrays["rewards"]
    _base(path, arrays, did=did)


def _broken_meta(path, did="evil/x-v0"):
    _base(path, meta='{"observation_space": ', did=did)


CASES = {
    "wrong_shape": (_with(observations=lambda a: np.zeros((6, 3), np.float32)), "shape"),
    "wrong_dtype": (_with(rewards=lambda a: np.array([b"x"] * 6)), "dtype"),
    "nan": (_with(observations=_set((1, 0), np.nan)), "NaN"),
    "inf": (_with(rewards=_set(0, np.inf)), "NaN or inf"),
    "action_out_of_range": (_with(actions=_set(0, 3)), "outside the action space"),
    "negative_action": (_with(actions=_set(0, -1)), "outside the action space"),
    "float_action": (_with(actions=_set(0, 1.5, np.float64)), "actions"),
    "decreasing_starts": (_with(episode_starts=lambda a: np.array([0, 4, 3])), "increasing"),
    "duplicate_starts": (_with(episode_starts=lambda a: np.array([0, 3, 3])), "increasing"),
    "starts_not_at_0": (_with(episode_starts=lambda a: np.array([1, 3, 5])), "increasing"),
    "missing_array": (_missing, "missing array rewards"),
    "broken_metadata": (_broken_meta, "metadata"),
    "env_id_imports": (_meta_build(env_id="this:CartPole-v1"), "import the module 'this'"),
    "huge_obs_space": (_meta_build(observation_space=json.dumps(
        {"type": "Box", "dtype": "float32", "shape": [10**9], "low": 0, "high": 1})),
        "observation space"),
    # issue 30: metadata that evaluation and the tables would trip over later
    "render_mode": (_spec_build({"render_mode": "human"}), "env_spec kwargs render_mode 'human'"),
    "kwarg_the_env_rejects": (_spec_build({"gravity": 20.0}),
                              "env_spec kwargs 'gravity' is not an argument of CartPole-v1"),
    "kwarg_of_gym_make": (_spec_build({"max_episode_steps": 10**9}),
                          "'max_episode_steps' is gymnasium.make's own"),
    "kwarg_of_make_vec": (_spec_build({"vectorization_mode": "async"}),
                          "'vectorization_mode' is gymnasium.make's own"),
    "kwargs_not_an_object": (_spec_build(["gravity"]), "env_spec kwargs is a JSON list"),
    "kwarg_swaps_the_env": (_meta_build(env_id="offbench/MiniGrid-DoorKey-5x5-image-v0",
                                        env_spec=json.dumps({"id": "x", "kwargs": {
                                            "minigrid_id": "this:Zen"}})),
                            "env_spec kwargs minigrid_id = 'this:Zen'"),
    "ref_score_string": (_meta_build(ref_min_score="22"), "ref_min_score is '22', not a finite"),
    "ref_score_bool": (_meta_build(ref_max_score=True), "ref_max_score is 'True'"),
    "ref_score_nan": (_meta_build(ref_max_score=float("nan")), "ref_max_score is 'nan'"),
    "ref_score_inf": (_meta_build(ref_min_score=float("-inf")), "ref_min_score is '-inf'"),
    "ref_score_huge_int": (_meta_build(ref_min_score=10**400), "ref_min_score is"),
    "ref_score_list": (_meta_build(ref_min_score=[1]), "ref_min_score is '[1]'"),
    "external_link": (_external_link, "ExternalLink"),
    "soft_link": (_soft_link, "SoftLink"),
    "external_raw_storage": (_external_raw, "external file"),
    "virtual_dataset": (_virtual, "virtual"),
    "bomb": (_bomb, "decompression bomb"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_crafted_file_is_refused_at_install(case, tmp_path):
    build, pattern = CASES[case]
    mirror = tmp_path / "mirror"
    plant_in_mirror(mirror, "evil/x-v0", build)
    r = run("download", "evil/x-v0", "--remote", str(mirror))
    one_line_error(r, pattern)
    assert not store.exists("evil/x-v0")


@pytest.mark.parametrize("case", sorted(CASES))
def test_crafted_file_is_refused_at_load(case):
    build, pattern = CASES[case]
    plant_in_store("evil/x-v0", build)
    from offbench.data import load_dataset

    with pytest.raises(DamagedDataError, match="damaged"):
        load_dataset("evil/x-v0")
    one_line_error(run("datasets", "info", "evil/x-v0"), pattern)
    r = run("datasets", "verify", "evil/x-v0")
    assert r.exit_code == 1 and "DAMAGED" in r.output


def test_env_id_naming_a_module_imports_nothing():
    from offbench.data.dataset import Dataset

    plant_in_store("evil/x-v0", _meta_build(env_id="this:CartPole-v1"))
    code = ("import sys, offbench\ntry:\n    offbench.load_dataset('evil/x-v0')\n"
            "except Exception as e:\n    print(type(e).__name__)\nprint('this' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.stdout.split() == ["DamagedDataError", "False"], p.stdout + p.stderr
    assert "Beautiful is better" not in p.stdout  # what importing `this` prints
    ds = offbench_dataset_kwargs()
    with pytest.raises(DamagedDataError, match="import the module 'this'"):
        Dataset(**ds, metadata={"env_spec": json.dumps({"id": "this:CartPole-v1"})})


def offbench_dataset_kwargs() -> dict:
    from tests._data_fixtures import ACT_SPACE, OBS_SPACE

    a = hand_built_arrays()
    return dict(id="t/x-v0", observations=a["observations"], actions=a["actions"],
                rewards=a["rewards"], next_observations=a["observations"],
                terminations=a["terminations"], truncations=a["truncations"],
                episode_starts=a["episode_starts"], observation_space=OBS_SPACE,
                action_space=ACT_SPACE)


def test_bomb_is_refused_without_reading_it():
    plant_in_store("evil/x-v0", _bomb)
    size = (store.dataset_dir("evil/x-v0") / "data.h5").stat().st_size
    assert size < 100_000
    p = run_subprocess("datasets", "info", "evil/x-v0", timeout=60)
    one_line_failure(p, "decompression bomb")


def test_size_cap_is_overridable_by_env(monkeypatch):
    did = write_hand_built("t/small-v0")
    monkeypatch.setenv("OFFBENCH_MAX_DATASET_BYTES", "64")
    one_line_error(run("datasets", "info", did), "OFFBENCH_MAX_DATASET_BYTES")
    monkeypatch.setenv("OFFBENCH_MAX_DATASET_BYTES", "lots")
    one_line_error(run("datasets", "info", did), "not a positive number")


def test_changing_an_external_file_cannot_change_what_load_returns():
    from offbench.data import load_dataset

    folder = plant_in_store("evil/x-v0", _external_raw)
    raw = external_raw_file(folder / "data.h5")
    for fill in (1.0, 7.0):
        np.full(6, fill, np.float32).tofile(raw)
        with pytest.raises(DamagedDataError, match="external file"):
            load_dataset("evil/x-v0")


# ---- item 10: non-regular files named by a manifest --------------------------------


def _plant_odd(did, kind, tmp_path):
    write_hand_built(did)
    folder = store.dataset_dir(did)
    data = folder / "data.h5"
    manifest = json.loads((folder / "manifest.json").read_text())
    if kind == "fifo":
        data.unlink()
        os.mkfifo(data)
    elif kind == "dev_zero":
        data.unlink()
        data.symlink_to("/dev/zero")
    elif kind == "symlink_out":
        target = tmp_path / "secret.h5"
        target.write_bytes(data.read_bytes())
        data.unlink()
        data.symlink_to(target)
    else:
        name = {"abs": "/dev/zero", "dotdot": "../x", "manifest_fifo": None}[kind]
        if name is None:
            (folder / "manifest.json").unlink()
            os.mkfifo(folder / "manifest.json")
            return
        manifest["files"][name] = {"sha256": "0" * 64, "size": 1}
    (folder / "manifest.json").write_text(json.dumps(manifest))


_PROBE = """
import json
from typer.testing import CliRunner
from offbench.cli import app
from offbench.data import load_dataset
from offbench.errors import DamagedDataError
r = CliRunner()
out = {}
for name, args in (("list", ["datasets", "list", "--json"]), ("verify", ["datasets", "verify"])):
    res = r.invoke(app, args)
    out[name] = [res.exit_code, res.output]
try:
    load_dataset("t/odd-v0")
    out["load"] = "loaded"
except DamagedDataError as exc:
    out["load"] = str(exc)
print(json.dumps(out))
"""


@pytest.mark.parametrize(
    "kind", ["fifo", "dev_zero", "symlink_out", "abs", "dotdot", "manifest_fifo"]
)
def test_odd_files_never_hang_list_verify_or_load(kind, tmp_path):
    write_hand_built("t/good-v0")
    _plant_odd("t/odd-v0", kind, tmp_path)
    # One real process with a timeout: a hang on a FIFO or /dev/zero fails, not blocks.
    p = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    code, listed = out["list"]
    rows = {r["id"]: r["status"] for r in json.loads(listed) if r["id"].startswith("t/")}
    assert code == 0 and rows == {"t/odd-v0": "DAMAGED", "t/good-v0": "installed, verified"}
    code, verified = out["verify"]
    assert code == 1 and "ok t/good-v0" in verified and "DAMAGED t/odd-v0" in verified
    assert "is damaged" in out["load"]


# ---- item 11: one malformed manifest does not break the others ----------------------


@pytest.mark.parametrize(
    "manifest",
    ['{"id": "t/bad-v0", "metadata": {}}', '{"id": "t/bad-v0", "files": null}',
     '{"id": 5, "files": {}}', '["t/bad-v0"]', "not json", '{"id": "t/other-v0", "files": {}}',
     '{"id": "t/bad-v0", "files": {"data.h5": {"size": "big", "sha256": "x"}}}'],
)
def test_one_malformed_manifest_does_not_break_list_and_verify(manifest):
    write_hand_built("t/good-v0")
    write_hand_built("t/bad-v0")
    (store.dataset_dir("t/bad-v0") / "manifest.json").write_text(manifest)
    r = run("datasets", "list", "--json")
    assert r.exit_code == 0, r.output
    rows = {x["id"]: x["status"] for x in json.loads(r.output) if x["id"].startswith("t/")}
    assert rows == {"t/good-v0": "installed, verified", "t/bad-v0": "DAMAGED"}
    r = run("datasets", "list")
    assert r.exit_code == 0 and "Traceback" not in r.output
    r = run("datasets", "verify")
    assert r.exit_code == 1 and "ok t/good-v0" in r.output and "DAMAGED t/bad-v0" in r.output


# ---- item 17: odd homes and permissions --------------------------------------------


@pytest.mark.parametrize("under", [False, True])
def test_home_that_is_or_is_under_a_file_is_one_line(under, tmp_path, monkeypatch):
    home = tmp_path / "home"
    home.write_text("not a folder")
    if under:
        home = home / "deeper"
    one_line_failure(run_subprocess(*CP, "--id", "t/x-v0", home=home, timeout=90), "is a file")
    monkeypatch.setenv("OFFBENCH_HOME", str(home))
    for args in (("datasets", "list"), ("datasets", "verify"), ("datasets", "delete", "t/x-v0")):
        one_line_error(run(*args), "is a file")


def test_unwritable_store_is_one_line_before_any_work(monkeypatch):
    def denied(path):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(store, "make_dirs", denied)
    with pytest.raises(InvalidInputError, match="cannot write to the dataset store"):
        write_hand_built("t/x-v0")


def test_unreadable_data_file_is_one_line(monkeypatch):
    did = write_hand_built()
    real_open = os.open

    def deny(path, flags, *a):
        if str(path).endswith("data.h5"):
            raise PermissionError(13, "Permission denied")
        return real_open(path, flags, *a)

    monkeypatch.setattr(store.os, "open", deny)
    one_line_error(run("datasets", "info", did), "cannot be read")
    r = run("datasets", "verify", did)
    assert r.exit_code == 1 and "cannot be read" in r.output


def test_unreadable_dataset_folder_is_listed_as_unreadable(monkeypatch):
    write_hand_built("t/good-v0")
    write_hand_built("t/locked-v0")
    locked = str(store.dataset_dir("t/locked-v0"))
    real_scandir = os.scandir

    def scandir(path):
        if str(path) == locked:
            raise PermissionError(13, "Permission denied")
        return real_scandir(path)

    monkeypatch.setattr(store.os, "scandir", scandir)
    rows = {x["id"]: x["status"] for x in json.loads(run("datasets", "list", "--json").output)
            if x["id"].startswith("t/")}
    assert rows == {"t/good-v0": "installed, verified", "t/locked-v0": "unreadable"}


def test_delete_that_cannot_finish_does_not_say_deleted(monkeypatch):
    did = write_hand_built()

    def fail(path, *a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(store.shutil, "rmtree", fail)
    r = run("datasets", "delete", did)
    one_line_error(r, "remove")
    assert "deleted" not in r.output.replace("could not all be deleted", "")


# ---- item 18: stale staging folders are cleaned, live ones kept ---------------------


def test_dead_writers_staging_is_removed_live_ones_kept():
    from offbench.fs import temp_name

    root = store.datasets_root()
    root.mkdir(parents=True)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = root / temp_name("install", "stage").replace(f".{os.getpid()}.", f".{dead.pid}.")
    live = root / temp_name("install", "stage").replace(f".{os.getpid()}.", f".{os.getppid()}.")
    for d in (stale, live):
        d.mkdir()
        (d / "data.h5").write_bytes(b"partial")
    write_hand_built("t/x-v0")
    assert not stale.exists() and live.exists()


def test_kill_between_rename_and_delete_leaves_nothing_for_long():
    from offbench.fs import temp_name

    did = write_hand_built()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    doomed = store.datasets_root() / temp_name("built-v0", "stage").replace(
        f".{os.getpid()}.", f".{dead.pid}.")
    os.replace(store.dataset_dir(did), doomed)
    write_hand_built("t/other-v0")
    assert not doomed.exists()
    assert store.installed_ids() == ["t/other-v0"]


# ---- item 19: modes follow the umask ------------------------------------------------


def test_store_files_are_world_readable_under_umask_022():
    old = os.umask(0o022)
    try:
        did = write_hand_built("t/modes/x-v0")
    finally:
        os.umask(old)
    root = store.datasets_root()
    folder = store.dataset_dir(did)
    for d in (root, root / "t", root / "t" / "modes", folder):
        assert stat.S_IMODE(d.stat().st_mode) == 0o755, d
    for f in folder.iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o644, f


# ---- auditor's regressions: hostile manifests and files seen from the outside ----------


def _rehash(did: str, data: bytes) -> None:
    """Replace a dataset's data.h5 and make its manifest agree, as a careful attacker would."""
    import hashlib

    folder = store.dataset_dir(did)
    (folder / "data.h5").write_bytes(data)
    m = json.loads((folder / "manifest.json").read_text())
    m["files"]["data.h5"] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    (folder / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize("case", ["not-hdf5", "truncated", "empty"])
def test_list_never_calls_a_file_that_is_not_a_dataset_verified(case):
    write_hand_built("t/good-v0")
    write_hand_built("t/bad-v0")
    data = (store.dataset_dir("t/bad-v0") / "data.h5").read_bytes()
    _rehash("t/bad-v0", {"not-hdf5": b"not hdf5 " * 100, "truncated": data[: len(data) // 2],
                         "empty": b""}[case])
    proc = run_subprocess("datasets", "list", "--json", timeout=90)
    assert proc.returncode == 0, proc.stderr
    rows = {r["id"]: r["status"] for r in json.loads(proc.stdout) if r["id"].startswith("t/")}
    assert rows == {"t/good-v0": "installed, verified", "t/bad-v0": "DAMAGED"}
    info = run("datasets", "info", "t/bad-v0")
    one_line_error(info, "t/bad-v0 is damaged")


def test_deeply_nested_or_oversized_manifest_is_damaged_not_a_traceback():
    write_hand_built("t/good-v0")
    write_hand_built("t/deep-v0")
    write_hand_built("t/huge-v0")
    (store.dataset_dir("t/deep-v0") / "manifest.json").write_text("[" * 100_000 + "]" * 100_000)
    folder = store.dataset_dir("t/huge-v0")
    m = json.loads((folder / "manifest.json").read_text())
    m["files"]["data.h5"]["size"] = 10**30
    (folder / "manifest.json").write_text(json.dumps(m))
    for args in (("datasets", "list"), ("datasets", "verify")):
        proc = run_subprocess(*args, timeout=90)
        text = proc.stdout + proc.stderr
        assert "Traceback" not in text and proc.returncode == (1 if "verify" in args else 0), text
        assert "t/deep-v0" in text and "t/huge-v0" in text and "t/good-v0" in text
    verify = run_subprocess("datasets", "verify", timeout=90).stdout
    assert "DAMAGED t/deep-v0" in verify and "DAMAGED t/huge-v0" in verify
    one_line_failure(run_subprocess("datasets", "info", "t/deep-v0"), "t/deep-v0 is damaged")


def test_rich_markup_in_a_manifest_is_shown_as_text_not_a_traceback():
    write_hand_built("t/good-v0")
    write_hand_built("t/mark-v0")
    folder = store.dataset_dir("t/mark-v0")
    m = json.loads((folder / "manifest.json").read_text())
    m["id"] = "[/][bold red]x[/bold red]"
    (folder / "manifest.json").write_text(json.dumps(m))
    for args, code in ((("datasets", "list"), 0), (("datasets", "verify"), 1)):
        proc = run_subprocess(*args, timeout=90, env={"COLUMNS": "400"})
        text = proc.stdout + proc.stderr
        assert proc.returncode == code and "Traceback" not in text, text
        assert "[/][bold red]x" in " ".join(text.split())


def test_info_of_a_damaged_dataset_says_damaged():
    write_hand_built("t/odd-v0")
    folder = store.dataset_dir("t/odd-v0")
    m = json.loads((folder / "manifest.json").read_text())
    m["files"]["pipe"] = dict(m["files"]["data.h5"])
    (folder / "manifest.json").write_text(json.dumps(m))
    os.mkfifo(folder / "pipe")
    proc = run_subprocess("datasets", "info", "t/odd-v0", "--json", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["status"].startswith("DAMAGED: pipe is not a regular file")


# ---- issue 30: kwargs that reach the evaluation env anyway -----------------------------


def test_an_env_rejecting_its_kwargs_at_evaluation_is_one_line():
    """A dataset installed before the metadata checks: the env's TypeError is one line."""
    from offbench.envs.evaluate import make_eval_env
    from offbench.errors import OffbenchError

    with pytest.raises(OffbenchError, match=r"cannot make evaluation env 'CartPole-v1' with "
                       r"the dataset's env_spec kwargs \['gravity'\]"):
        make_eval_env("CartPole-v1", 2, gravity=20.0)


def test_a_minigrid_id_from_kwargs_that_imports_is_refused_before_importing():
    code = ("import sys\nfrom offbench.envs.minigrid import make_image_env\ntry:\n"
            "    make_image_env('this:Zen')\nexcept Exception as e:\n    print(type(e).__name__)\n"
            "print('this' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.stdout.split() == ["InvalidInputError", "False"], p.stdout + p.stderr
    assert "Beautiful is better" not in p.stdout


def test_every_registered_envs_own_env_spec_passes_the_metadata_check():
    """The kwargs checks refuse what a dataset adds, never what Gymnasium itself records."""
    import gymnasium as gym

    from offbench.data.integrity import check_metadata

    specs = [s for s in gym.registry.values() if isinstance(s.entry_point, str)]
    assert any(s.kwargs for s in specs)  # some carry kwargs (the MiniGrid variants' ids)
    for s in specs:
        check_metadata({"env_id": s.id, "env_spec": s.to_json()}, s.id)
