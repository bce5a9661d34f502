"""Fault suite for `offbench sweep`'s protocol files (issue 30): a protocol file is data
that people share. It is read like every other input file (a regular file, size-capped,
one line on any error, never a wait on a FIFO or a device), and it imports no code unless
the user passes --allow-import. Real processes with timeouts, so a hang fails the test."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from offbench.errors import InvalidInputError
from offbench.sweep.protocol import MAX_PROTOCOL_BYTES, load_protocol
from tests._cli import one_line_error, one_line_failure, run, run_subprocess

CART = "offbench/cartpole/dqlrnd-v0"
ZEN = "Beautiful is better than ugly"  # what importing `this` prints
TOY = "tests._agent_fixtures:ToyAgent"


def protocol(tmp_path: Path, algos: str = '["dql"]', extra: str = "") -> Path:
    path = tmp_path / "protocol.toml"
    path.write_text(f'runs = "runs"\nalgos = {algos}\ndatasets = ["{CART}"]\nseeds = "0"\n'
                    f"[settings]\nnum_updates = 100\n{extra}")
    return path


def _special(tmp_path: Path, kind: str) -> Path:
    if kind == "dev-zero":
        return Path("/dev/zero")
    if kind == "fifo":
        os.mkfifo(tmp_path / "fifo.toml")  # nobody ever writes: a blocking read never returns
        return tmp_path / "fifo.toml"
    if kind == "folder":
        (tmp_path / "dir.toml").mkdir()
        return tmp_path / "dir.toml"
    (tmp_path / "zero.toml").symlink_to("/dev/zero")  # a link is followed, then refused
    return tmp_path / "zero.toml"


@pytest.mark.parametrize("kind", ["dev-zero", "fifo", "folder", "link-to-dev-zero"])
def test_a_protocol_that_is_not_a_regular_file_is_one_line_and_never_waited_on(tmp_path, kind):
    proc = run_subprocess("sweep", "--protocol", _special(tmp_path, kind), "--dry-run",
                          timeout=60)
    one_line_failure(proc, "is not a regular file (a device, FIFO or folder)")
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("content, pattern", [
    (b"#" * (MAX_PROTOCOL_BYTES + 1), "over the 1 MiB cap for protocol files"),
    (bytes(range(256)) * 8, "not UTF-8 text"),
    (b"a = " + b"[" * 100_000, "not valid TOML"),
    (b'algos = ["dql"\n', "not valid TOML"),
    (b"\x00\x01garbage = = =", "not valid TOML"),
])
def test_garbage_in_a_protocol_file_is_one_line_naming_the_file(tmp_path, content, pattern):
    path = tmp_path / "protocol.toml"
    path.write_bytes(content)
    res = run("sweep", "--protocol", str(path), "--dry-run")
    one_line_error(res, pattern)
    assert str(path) in "".join(res.output.split())


def test_a_protocol_at_exactly_the_cap_is_read(tmp_path):
    path = protocol(tmp_path)
    text = path.read_bytes()
    path.write_bytes(text + b"#" * (MAX_PROTOCOL_BYTES - len(text) - 1) + b"\n")
    assert path.stat().st_size == MAX_PROTOCOL_BYTES
    assert load_protocol(path).algos == ("dql",)


@pytest.mark.parametrize("edit, pattern", [
    (lambda t: t.replace('seeds = "0"', 'seeds = "0"\ncommitted = "yes"'),
     "committed: expected true or false, got 'yes'"),
    (lambda t: t.replace('runs = "runs"', "runs = 3"), "runs: expected a string"),
    (lambda t: t + f'[[group]]\nname = 7\ndatasets = ["{CART}"]\n',
     "group[0].name: expected a string"),
    (lambda t: t + f'[[group]]\nqerror = "on"\ndatasets = ["{CART}"]\n',
     "group[0].qerror: expected true or false"),
    (lambda t: t + 'lr = "fast"\n', "settings of dql: --set lr=fast: expected a float"),
    (lambda t: t + 'lr = [1e-3, "fast"]\n', "settings of dql: --set lr=fast"),
    (lambda t: t + "hidden = 1.5\n", "settings of dql: hidden must be comma-separated"),
    (lambda t: t + 'precision = "fp99"\n', "settings of dql: --precision 'fp99'"),
])
def test_a_wrong_type_is_one_line_before_any_cell(tmp_path, edit, pattern):
    path = protocol(tmp_path)
    path.write_text(edit(path.read_text()))
    res = run("sweep", "--protocol", str(path), "--no-tables", "--quiet")  # not a dry run
    one_line_error(res, pattern)
    assert str(path) in "".join(res.output.split())
    assert not (tmp_path / "runs").exists()  # refused before any cell started


# ---- algorithms: registered ones only, unless --allow-import --------------------------


@pytest.mark.parametrize("args", [("--dry-run",), ("--no-tables", "--quiet")])
def test_an_import_path_in_a_protocol_imports_nothing_without_the_flag(tmp_path, args):
    path = protocol(tmp_path, '["dql", "this:Zen"]')
    proc = run_subprocess("sweep", "--protocol", path, *args, timeout=120)
    one_line_failure(proc, "algos: 'this:Zen' is an import path, not a registered algorithm; "
                     "a protocol file imports no code unless you pass --allow-import")
    assert ZEN not in proc.stdout + proc.stderr
    assert not (tmp_path / "runs").exists()


def test_loading_such_a_protocol_leaves_the_module_unimported(tmp_path):
    path = protocol(tmp_path, '["this:Zen"]')
    code = ("import sys\nfrom offbench.sweep.protocol import load_protocol\n"
            f"try:\n    load_protocol({str(path)!r})\nexcept Exception as e:\n"
            "    print(type(e).__name__)\nprint('this' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert p.stdout.split() == ["InvalidInputError", "False"], p.stdout + p.stderr
    assert ZEN not in p.stdout


def test_with_allow_import_the_protocol_imports_as_before(tmp_path):
    path = protocol(tmp_path, '["this:Zen"]')
    proc = run_subprocess("sweep", "--protocol", path, "--dry-run", "--allow-import",
                          timeout=120)
    assert ZEN in proc.stdout  # imported: the user said the file is trusted
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "module 'this' has no 'Zen'" in proc.stderr  # and then checked, as before
    proto = load_protocol(protocol(tmp_path, f'["{TOY}"]'), allow_import=True)
    assert proto.algos == (TOY,)
    with pytest.raises(InvalidInputError, match="--allow-import"):
        load_protocol(protocol(tmp_path, f'["{TOY}"]'))


def test_the_command_line_may_name_an_import_path_itself(tmp_path):
    """--algos is what the user typed (as `offbench eval --algo` takes it), not the file."""
    proto = load_protocol(protocol(tmp_path), {"algos": [TOY]})
    assert proto.algos == (TOY,)


def test_an_installed_plugin_is_registered_and_needs_no_flag(tmp_path, monkeypatch):
    site = tmp_path / "site"
    info = site / "offbench_toy-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: offbench-toy\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[offbench.algos]\ntoyplug = {TOY}\n")
    monkeypatch.syspath_prepend(str(site))
    assert load_protocol(protocol(tmp_path, '["toyplug", "dql"]')).algos == ("toyplug", "dql")
