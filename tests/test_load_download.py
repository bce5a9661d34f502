"""``load_dataset`` downloads standard ids by default; every command on an uninstalled
standard id says "not installed" and how to get it, never "unknown" or a did-you-mean of
the id itself (issue 13, item 4)."""

from __future__ import annotations

import json

import pytest

import offbench
from offbench.data import catalog_entries, mirror, store
from offbench.data.ids import NotInstalledError
from offbench.errors import DamagedDataError, OffbenchError, UnknownIdError
from tests._cli import one_line_error, one_line_failure, run, run_subprocess
from tests._data_fixtures import write_hand_built

# The id of the issue's report (2 MB); SMALL (100 transitions) where any standard id will do.
DID = "offbench/acrobot/dqlrnd-v0"
SMALL = "offbench/gridworld/narrow-v1"


def test_load_dataset_downloads_a_standard_id_and_says_where_once(capsys):
    assert not store.exists(DID)
    ds = offbench.load_dataset(DID)
    assert len(ds) == catalog_entries()[DID]["total_steps"] == 100_000
    assert store.verify(DID) == []
    lines = capsys.readouterr().err.splitlines()
    assert lines == [f"offbench: installed {DID} at {store.dataset_dir(DID)} "
                     f"(from {mirror.default_remote()})"]
    offbench.load_dataset(DID)
    assert capsys.readouterr().err == ""  # once: a second load is silent


def test_download_false_refuses_with_not_installed_not_unknown():
    with pytest.raises(NotInstalledError) as caught:
        offbench.load_dataset(SMALL, download=False)
    assert not isinstance(caught.value, UnknownIdError)
    assert str(caught.value) == (
        f"dataset {SMALL} is not installed; run `offbench download {SMALL}` or call "
        f"load_dataset('{SMALL}', download=True)")
    assert not store.exists(SMALL)


def test_an_id_outside_the_catalog_is_unknown_with_a_suggestion_that_is_not_itself():
    with pytest.raises(UnknownIdError, match="Did you mean 'offbench/gridworld/narrow-v1'"):
        offbench.load_dataset("offbench/gridworld/narow-v1")
    assert not store.exists("offbench/gridworld/narrow-v1")


def test_remote_argument_fetches_from_that_mirror(tmp_path, monkeypatch):
    did = write_hand_built("t/hand/built-v0")
    root = mirror.publish([did], tmp_path / "m")
    store.delete(did)
    with pytest.raises(UnknownIdError, match="unknown dataset"):
        offbench.load_dataset(did)  # not standard and no mirror named: nothing to ask
    assert len(offbench.load_dataset(did, remote=str(root))) == 6
    store.delete(did)
    monkeypatch.setenv("OFFBENCH_REMOTE", str(root))
    assert len(offbench.load_dataset(did)) == 6
    # A standard id is fetched from the named mirror too, which here does not offer it.
    with pytest.raises(UnknownIdError, match=f"does not offer '{SMALL}'"):
        offbench.load_dataset(SMALL)
    assert not store.exists(SMALL)


def test_a_damaged_standard_id_is_reported_not_downloaded_over():
    folder = store.dataset_dir(SMALL)
    folder.mkdir(parents=True)
    (folder / "data.h5").write_bytes(b"half a download")
    with pytest.raises(DamagedDataError, match="damaged"):
        offbench.load_dataset(SMALL)
    assert (folder / "data.h5").read_bytes() == b"half a download"


@pytest.mark.parametrize("args, consequence", [
    (("datasets", "verify"), "nothing to verify"),
    (("datasets", "delete"), "nothing to delete"),
    (("datasets", "delete", "--force"), "nothing to delete"),
    (("datasets", "export", "--to-minari"), "nothing to export"),
])
def test_store_commands_on_an_uninstalled_standard_id_say_how_to_get_it(args, consequence):
    r = run(*args[:2], DID, *args[2:])
    one_line_error(r, f"dataset {DID} is not installed, so there is {consequence}; run "
                      f"`offbench download {DID}`")
    assert "Did you mean" not in r.output and "unknown" not in r.output
    assert not store.exists(DID)  # the store commands never download


def test_publish_of_an_uninstalled_standard_id_says_how_to_get_it(tmp_path):
    r = run("datasets", "publish", DID, "--to", str(tmp_path / "m"))
    one_line_error(r, f"{DID} is not installed, so it cannot be published. "
                      f"`offbench download {DID}` installs it")


def test_info_on_an_uninstalled_standard_id_describes_it_from_the_catalog():
    r = run("datasets", "info", DID, "--json")
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["installed"] is False and info["total_steps"] == 100_000
    assert info["status"] == f"not installed; `offbench download {DID}` installs it"
    r = run("datasets", "info", DID)
    assert r.exit_code == 0, r.output
    assert f"`offbench download {DID}` installs it" in " ".join(r.output.replace("│", " ").split())
    assert not store.exists(DID)


def test_real_cli_on_a_fresh_store_as_in_the_issue():
    for cmd in (("datasets", "verify"), ("datasets", "export")):
        args = (*cmd, DID, *(("--to-minari",) if cmd[1] == "export" else ()))
        p = run_subprocess(*args)
        one_line_failure(p, f"dataset {DID} is not installed")
        assert f"`offbench download {DID}`" in " ".join(p.stderr.split())
        assert f"Did you mean '{DID}'" not in p.stderr
    p = run_subprocess("download", DID, "--json")
    assert p.returncode == 0, p.stderr
    assert run_subprocess("datasets", "verify", DID).returncode == 0


def test_no_message_suggests_the_id_it_was_asked_about():
    """Every path that can name an id it lacks, asked about a known-but-absent id."""
    write_hand_built("t/cartpole/random-v0")  # a near neighbour of the ids asked about
    outputs = []
    for did in ("t/cartpole/random-v1", SMALL):
        for args in (("datasets", "info"), ("datasets", "verify"), ("datasets", "delete"),
                     ("datasets", "export", "--to-minari")):
            outputs.append((did, run(*args[:2], did, *args[2:]).output))
        try:
            offbench.load_dataset(did, download=False)
        except OffbenchError as exc:
            outputs.append((did, str(exc)))
    assert len(outputs) == 10
    for did, text in outputs:
        assert f"Did you mean '{did}'" not in text, text
