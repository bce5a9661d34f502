"""The datasets / collect CLI: exit codes, one-line errors, tables and JSON."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import offbench
from offbench.data import store
from tests._cli import one_line_error, run
from tests._data_fixtures import collect_random, write_hand_built


def test_collect_then_list_info_verify_delete():
    r = run(
        "collect", "--env", "CartPole-v1", "--steps", "300", "--id", "t/cp/random-v0", "--quiet"
    )
    assert r.exit_code == 0, r.output
    assert "wrote t/cp/random-v0: 300 steps" in r.output
    r = run("datasets", "list", "--json")
    rows = json.loads(r.output)
    assert [x["id"] for x in rows if x["status"] == "installed, verified"] == ["t/cp/random-v0"]
    r = run("datasets", "info", "t/cp/random-v0", "--json")
    info = json.loads(r.output)
    assert info["metadata"]["total_steps"] == 300 and len(info["files"]["data.h5"]["sha256"]) == 64
    r = run("datasets", "info", "t/cp/random-v0")
    assert r.exit_code == 0 and "CartPole-v1" in r.output
    r = run("datasets", "verify")
    assert r.exit_code == 0 and "ok t/cp/random-v0" in r.output
    r = run("datasets", "delete", "t/cp/random-v0")
    assert r.exit_code == 0
    assert store.installed_ids() == []


def test_verify_reports_damage_with_exit_1():
    did = write_hand_built()
    path = store.dataset_dir(did) / "data.h5"
    data = bytearray(path.read_bytes())
    data[100] ^= 0xFF
    path.write_bytes(bytes(data))
    r = run("datasets", "verify", did)
    assert r.exit_code == 1
    assert "DAMAGED" in r.output and "sha256 mismatch" in r.output


@pytest.mark.parametrize(
    "args, pattern",
    [
        (
            ("collect", "--env", "CartPole-v9", "--steps", "10", "--id", "t/x-v0"),
            "unknown environment 'CartPole-v9'",
        ),
        (("collect", "--env", "Pendulum-v1", "--steps", "10", "--id", "t/x-v0"), "not Discrete"),
        (
            ("collect", "--env", "CartPole-v1", "--steps", "0", "--id", "t/x-v0"),
            "--steps must be a positive",
        ),
        (
            ("collect", "--env", "CartPole-v1", "--steps", "-5", "--id", "t/x-v0"),
            "--steps must be a positive",
        ),
        (
            ("collect", "--env", "CartPole-v1", "--steps", "10", "--id", "bad id"),
            "not a dataset id",
        ),
        (
            (
                "collect",
                "--env",
                "CartPole-v1",
                "--steps",
                "10",
                "--id",
                "t/x-v0",
                "--policy",
                "randm",
            ),
            "Did you mean 'random'",
        ),
        (("datasets", "info", "t/nothing-v0"), "unknown dataset 't/nothing-v0'"),
        (("datasets", "verify", "t/nothing-v0"), "not installed"),
        (("datasets", "delete", "t/nothing-v0"), "not installed"),
    ],
)
def test_bad_input_is_one_clear_line(args, pattern):
    one_line_error(run(*args), pattern)


def test_existing_id_with_different_content_is_refused():
    collect_random("t/cp/random-v0", steps=100, seed=0)
    r = run(
        "collect", "--env", "CartPole-v1", "--steps", "100", "--seed", "1", "--id", "t/cp/random-v0"
    )
    one_line_error(r, "t/cp/random-v1")


def test_did_you_mean_for_unknown_dataset():
    write_hand_built("t/cartpole/random-v0")
    one_line_error(
        run("datasets", "info", "t/cartpole/randm-v0"), "Did you mean 't/cartpole/random-v0'"
    )


def test_damaged_file_is_one_line_on_info():
    did = write_hand_built()
    (store.dataset_dir(did) / "data.h5").write_bytes(b"\x89HDF\r\n\x1a\n truncated")
    r = run("datasets", "export", did, "--to-minari")
    one_line_error(r, "damaged")


def test_export_to_minari_via_cli():
    import minari

    did = collect_random(steps=200)
    r = run("datasets", "export", did, "--to-minari")
    assert r.exit_code == 0, r.output
    assert minari.load_dataset(did).total_steps == 200


def test_real_console_script_exit_code_and_stderr():
    p = subprocess.run(
        [sys.executable, "-m", "offbench.cli", "datasets", "info", "t/none-v0"],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and "unknown dataset" in p.stderr
    p = subprocess.run(
        [sys.executable, "-m", "offbench.cli", "--help"], capture_output=True, text=True
    )
    assert p.returncode == 0 and "collect" in p.stdout and "datasets" in p.stdout


def test_list_says_which_dataset_supersedes_an_old_version():
    rows = {r["id"]: r for r in json.loads(run("datasets", "list", "--json").stdout)}
    assert rows["offbench/gridworld/random-v0"]["superseded_by"] == "offbench/gridworld/partial-v1"
    assert "superseded_by" not in rows["offbench/gridworld/partial-v1"]


def test_info_reports_the_budget_cut_episode_apart_from_the_returns():
    from tests._data_fixtures import write_budget_cut

    did = write_budget_cut()
    info = json.loads(run("datasets", "info", did, "--json").stdout)
    assert (info["mean_return"], info["min_return"], info["max_return"]) == (2.5, 2.0, 3.0)
    assert info["complete_episodes"] == 2 and info["fragment_episodes"] == 0
    assert info["cut_episodes"] == [{"episode": 2, "length": 2, "return": 20.0}]
    r = run("datasets", "info", did)
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.replace("│", " ").split())
    assert "2 (ended by termination, or the 3-step time limit)" in text
    assert "mean 2.50 (min 2.0, max 3.0; complete episodes)" in text
    assert "episode 2: 2 steps, return 20.0 (stopped by the collection budget" in text


def test_info_of_a_collected_dataset_adds_up():
    did = collect_random("t/cp/random-v0", steps=300, seed=3)
    info = json.loads(run("datasets", "info", did, "--json").stdout)
    ds = offbench.load_dataset(did)
    cut = info["cut_episodes"]
    assert info["complete_episodes"] + len(cut) == ds.num_episodes
    assert len(cut) == 1 and cut[0]["length"] == ds.episode_lengths[-1] < 500
    assert info["max_return"] == max(ds.episode_returns[:-1])
