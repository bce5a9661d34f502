"""Mirrors: publish, download over file:// and HTTP (served on 127.0.0.1), resume, and every
failure leaving the store exactly as it was."""

from __future__ import annotations

import errno
import json
import shutil

import pytest
from _mirror_fixtures import MirrorServer, closed_port, install_random_dataset, store_snapshot
from typer.testing import CliRunner

import offbench
import offbench.cli.mirror  # noqa: F401  (registers download/publish until cli/__init__ does)
from offbench.cli import app
from offbench.data import dataset_rows, mirror, store
from offbench.errors import OffbenchError

DID = "test/cartpole/random-v0"
DATA_REL = "test/cartpole/random-v0/data.h5"


@pytest.fixture
def published(tmp_path):
    """A mirror folder holding DID, the original bytes, and an empty store again."""
    src = install_random_dataset(DID)
    original = {n: (src / n).read_bytes() for n in mirror.FILES}
    root = mirror.publish([DID], tmp_path / "mirror")
    store.delete(DID)
    return root, original


def installed_bytes(did: str) -> dict[str, bytes]:
    path = store.dataset_dir(did)
    return {n: (path / n).read_bytes() for n in mirror.FILES}


def test_publish_writes_a_mirror_layout_byte_for_byte(tmp_path):
    src = install_random_dataset(DID)
    root = mirror.publish([DID], tmp_path / "m")
    index = json.loads((root / "index.json").read_text())
    files = index["datasets"][DID]["files"]
    for name in mirror.FILES:
        assert (root / files[name]["path"]).read_bytes() == (src / name).read_bytes()
        assert files[name]["sha256"] == store.sha256_file(src / name)
        assert files[name]["size"] == (src / name).stat().st_size
    assert index["datasets"][DID]["metadata"]["total_steps"] == 3000
    # publishing the same content again is a no-op, not an error
    mirror.publish([DID], root)
    assert json.loads((root / "index.json").read_text()) == index


def test_publish_refuses_other_content_under_a_listed_id(tmp_path):
    install_random_dataset(DID, seed=0)
    root = mirror.publish([DID], tmp_path / "m")
    before = (root / "index.json").read_bytes()
    store.delete(DID)
    install_random_dataset(DID, seed=1)
    with pytest.raises(OffbenchError, match="immutable.*random-v1"):
        mirror.publish([DID], root)
    assert (root / "index.json").read_bytes() == before


def test_publish_unknown_id_is_one_clear_error(tmp_path):
    with pytest.raises(OffbenchError, match="not installed"):
        mirror.publish(["test/nothing-v0"], tmp_path / "m")


def test_file_mirror_round_trip(published):
    root, original = published
    for remote in (str(root), root.as_uri()):
        path = mirror.download(DID, remote=remote)
        assert installed_bytes(DID) == original
        assert store.verify(DID) == []
        assert offbench.load_dataset(DID).metadata["total_steps"] == 3000
        store.delete(DID)
    assert path == store.dataset_dir(DID)


def test_http_download_verifies_and_installs(published):
    root, original = published
    seen = []
    with MirrorServer(root) as srv:
        mirror.download(DID, remote=srv.url, progress=lambda done, total: seen.append((done, total)))
    assert installed_bytes(DID) == original
    assert store.verify(DID) == []
    total = sum(len(b) for b in original.values())
    assert seen[-1] == (total, total)
    assert all(a <= b for (a, _), (b, _) in zip(seen, seen[1:], strict=False))
    # nothing is left in the download cache once installed
    assert not list((store.offbench_home() / "downloads").rglob("*.part"))


def test_dropped_connection_then_resume(published):
    root, original = published
    size = len(original["data.h5"])
    with MirrorServer(root) as srv:
        srv.drop_once.add(DATA_REL)
        with pytest.raises(OffbenchError, match="connection dropped.*again to resume"):
            mirror.download(DID, remote=srv.url)
        assert not store.is_installed(DID)
        assert store_snapshot() == {}
        part = store.offbench_home() / "downloads" / "test/cartpole/random-v0/data.h5.part"
        have = part.stat().st_size
        assert 0 < have < size
        mirror.download(DID, remote=srv.url)
        data_requests = [r for r in srv.requests if r[0] == DATA_REL]
    assert data_requests == [(DATA_REL, None), (DATA_REL, f"bytes={have}-")]
    assert installed_bytes(DID) == original


def test_server_ignoring_range_restarts_from_zero(published):
    root, original = published
    with MirrorServer(root) as srv:
        srv.drop_once.add(DATA_REL)
        with pytest.raises(OffbenchError):
            mirror.download(DID, remote=srv.url)
        srv.ignore_range = True
        mirror.download(DID, remote=srv.url)
    assert installed_bytes(DID) == original


def test_flipped_byte_is_refused_and_nothing_installed(published):
    root, _ = published
    with MirrorServer(root) as srv:
        srv.flip.add(DATA_REL)
        with pytest.raises(OffbenchError, match="sha256"):
            mirror.download(DID, remote=srv.url)
    assert store_snapshot() == {}
    assert not list((store.offbench_home() / "downloads").rglob("*.part"))


def test_flipped_byte_in_a_local_mirror_is_refused(published):
    root, _ = published
    f = root / DATA_REL
    data = bytearray(f.read_bytes())
    data[100] ^= 1
    f.write_bytes(bytes(data))
    with pytest.raises(OffbenchError, match="sha256"):
        mirror.download(DID, remote=str(root))
    assert store_snapshot() == {}


def test_404_and_unknown_id(published):
    root, _ = published
    with MirrorServer(root) as srv:
        srv.missing.add(DATA_REL)
        with pytest.raises(OffbenchError, match="404"):
            mirror.download(DID, remote=srv.url)
        with pytest.raises(OffbenchError, match="does not offer.*Did you mean 'test/cartpole/random-v0'"):
            mirror.download("test/cartpole/randon-v0", remote=srv.url)
    assert store_snapshot() == {}


def test_unreachable_host_is_a_clear_error(published):
    with pytest.raises(OffbenchError, match="cannot reach mirror"):
        mirror.download(DID, remote=f"http://127.0.0.1:{closed_port()}")
    assert store_snapshot() == {}


def test_disk_error_leaves_the_store_as_it_was(published, monkeypatch):
    root, _ = published
    install_random_dataset("test/other-v0", steps=200)
    before = store_snapshot()

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(mirror, "_move", full_disk)
    with pytest.raises(OffbenchError, match="disk error.*No space left"):
        mirror.download(DID, remote=str(root))
    assert store_snapshot() == before
    assert not store.is_installed(DID)


def test_download_is_idempotent_and_refuses_to_replace_other_content(published):
    root, _ = published
    mirror.download(DID, remote=str(root))
    mirror.download(DID, remote=str(root))  # already there: fine
    store.delete(DID)
    install_random_dataset(DID, seed=5)
    before = store_snapshot()
    with pytest.raises(OffbenchError, match="different data"):
        mirror.download(DID, remote=str(root))
    assert store_snapshot() == before


def test_offbench_remote_env_var_and_load_dataset_download(published, monkeypatch):
    root, original = published
    monkeypatch.setenv("OFFBENCH_REMOTE", str(root))
    assert mirror.default_remote() == str(root)
    ds = offbench.load_dataset(DID, download=True)
    assert len(ds) == 3000
    assert installed_bytes(DID) == original


def test_mirror_without_index_is_a_clear_error(tmp_path):
    with pytest.raises(OffbenchError, match="no index.json"):
        mirror.fetch_index(str(tmp_path))
    with pytest.raises(OffbenchError, match="unsupported scheme"):
        mirror.fetch_index("ftp://example.org/m")


def test_list_remote_shows_what_a_mirror_offers(published):
    root, _ = published
    with MirrorServer(root) as srv:
        rows = dataset_rows(remote=srv.url)
    row = next(r for r in rows if r["id"] == DID)
    assert row["total_steps"] == 3000 and row["status"] == "not installed"


def test_cli_publish_then_download_over_http(tmp_path):
    runner = CliRunner()
    src = install_random_dataset(DID)
    original = {n: (src / n).read_bytes() for n in mirror.FILES}
    res = runner.invoke(app, ["datasets", "publish", DID, "--to", str(tmp_path / "m")])
    assert res.exit_code == 0, res.output
    store.delete(DID)
    with MirrorServer(tmp_path / "m") as srv:
        res = runner.invoke(app, ["download", DID, "--remote", srv.url, "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.stdout)
        assert out["verified"] is True and out["sha256"] == store.sha256_file(src / "data.h5")
        assert installed_bytes(DID) == original
        store.delete(DID)
        srv.flip.add(DATA_REL)
        res = runner.invoke(app, ["download", DID, "--remote", srv.url])
    assert res.exit_code == 2
    assert "sha256" in res.output and "Traceback" not in res.output
    assert not store.is_installed(DID)


def test_download_copies_from_a_moved_mirror(published, tmp_path):
    """A mirror is relocatable: index paths are relative to its root."""
    root, original = published
    moved = shutil.move(str(root), str(tmp_path / "elsewhere"))
    mirror.download(DID, remote=moved)
    assert installed_bytes(DID) == original


def test_a_damaged_installed_copy_is_reported_not_silently_kept(published):
    root, _ = published
    mirror.download(DID, remote=str(root))
    f = store.dataset_dir(DID) / "data.h5"
    f.write_bytes(f.read_bytes()[:-10])
    before = store_snapshot()
    with pytest.raises(OffbenchError, match="damaged.*datasets delete"):
        mirror.download(DID, remote=str(root))
    assert store_snapshot() == before
