"""Resume checks what it resumes, agents' outputs are checked, and the tensorboard logger
fails in one line: each from the outside, as a real `offbench eval` process (issue 30)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from offbench.data.store import dataset_dir
from offbench.runs import load_checkpoint, read_jsonl, run_path
from tests._agent_fixtures import install_cartpole
from tests._cli import one_line_failure, run, run_subprocess

FAST = ["--set", "hidden=16,16", "--set", "batch_size=32", "--quiet"]
A, B = "test/cartpole/a-v0", "test/cartpole/b-v0"


def _eval(dataset_id, out, *extra, algo="bc", every="10"):
    return ["eval", "--algo", algo, "--dataset", dataset_id, "--seeds", "0", "--out", str(out),
            "--eval-every", every, "--eval-episodes", "1", *extra]


@pytest.fixture
def trained(tmp_path):
    """A bc run of 10 updates on A, and what its files hold; a --steps 20 --resume would
    continue it from its checkpoint."""
    install_cartpole(A, steps=1500)
    out = tmp_path / "runs"
    assert run(*_eval(A, out, "--steps", "10", *FAST)).exit_code == 0
    run_dir = run_path(out, A, "bc", 0)
    return out, run_dir, _files(run_dir)


def _files(run_dir: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(run_dir.iterdir()) if p.is_file()}


def _moved(out: Path, run_dir: Path, dataset_id: str, algo: str) -> Path:
    """The run folder moved to where `--dataset dataset_id --algo algo` looks for it."""
    to = run_path(out, dataset_id, algo, 0)
    to.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(run_dir, to)
    return to


def _other_dataset(out, run_dir):
    install_cartpole(B, steps=1500)
    return _moved(out, run_dir, B, "bc"), {"dataset_id": B}


def _other_algo(out, run_dir):
    return _moved(out, run_dir, A, "dql"), {"algo": "dql"}


def _replaced_data(out, run_dir):
    shutil.rmtree(dataset_dir(A))  # deleted and collected again: same id, other data
    install_cartpole(A, steps=1600)
    return run_dir, {}


def _other_option(out, run_dir):
    return run_dir, {"extra": ["--set", "lr=0.001"]}


def _other_schedule(out, run_dir):
    return run_dir, {"every": "5"}


@pytest.mark.parametrize("change, pattern", [
    (_other_dataset, f"the run's dataset is '{A}', this command asks for '{B}'; resume with "
                     f"--dataset {A}"),
    (_other_algo, "the run's algo is 'bc', this command asks for 'dql'; resume with --algo bc"),
    (_replaced_data, "the run's dataset has sha256"),
    (_other_option, "the run's lr is 0.0003, this command asks for 0.001; resume with "
                    "--set lr=0.0003"),
    (_other_schedule, "the run's eval_every is 10, this command asks for 5; resume with "
                      "--eval-every 10"),
])
def test_resume_of_another_run_is_one_line_and_trains_nothing(change, pattern, trained):
    out, run_dir, before = trained
    run_dir, asked = change(out, run_dir)
    proc = run_subprocess(*_eval(asked.pop("dataset_id", A), out, "--steps", "20", *FAST,
                                 *asked.pop("extra", []), "--resume", **asked))
    one_line_failure(proc, pattern)
    assert "--out" in proc.stderr + proc.stdout  # the other fix: a new run elsewhere
    assert _files(run_dir) == before  # nothing trained, nothing rewritten


def _bad_json(config):
    return "{\"algo\": "


def _wrong_type(config):
    return json.dumps({**config, "algo": 5})


def _missing_key(config):
    return json.dumps({k: v for k, v in config.items() if k != "dataset"})


def _sha_not_text(config):
    return json.dumps({**config, "dataset": {**config["dataset"], "sha256": 12}})


@pytest.mark.parametrize("damage, pattern", [
    (_bad_json, "config.json is damaged (unreadable JSON"),
    (_wrong_type, "config.json is damaged (missing or wrong 'algo')"),
    (_missing_key, "config.json is damaged (missing or wrong 'dataset')"),
    (_sha_not_text, "config.json is damaged (missing or wrong 'dataset.sha256')"),
])
def test_a_damaged_config_json_is_refused_not_trained_past(damage, pattern, trained):
    out, run_dir, _ = trained
    config = json.loads((run_dir / "config.json").read_text())
    (run_dir / "config.json").write_text(damage(config))
    before = _files(run_dir)
    one_line_failure(run_subprocess(*_eval(A, out, "--steps", "20", *FAST, "--resume")),
                     pattern)
    assert _files(run_dir) == before
    assert load_checkpoint(run_dir / "checkpoint.pt")["update"] == 10


@pytest.mark.parametrize("agent, pattern", [
    ("NanQAgent", "agent tests._agent_fixtures:NanQAgent returned non-finite Q-values at "
                  "update 10 (seed 0)"),
    ("WildActionAgent", "agent tests._agent_fixtures:WildActionAgent returned action 2, "
                        "outside the action space Discrete(2)"),
])
def test_an_agent_with_bad_outputs_stops_in_one_line_without_a_summary(agent, pattern,
                                                                       tmp_path):
    install_cartpole(A, steps=1500)
    out = tmp_path / "runs"
    algo = f"tests._agent_fixtures:{agent}"
    one_line_failure(run_subprocess(*_eval(A, out, "--steps", "20", "--quiet", algo=algo)),
                     pattern)
    run_dir = run_path(out, A, algo, 0)
    assert not (run_dir / "summary.json").exists()
    assert read_jsonl(run_dir / "evals.jsonl") == []  # no evaluation of it recorded


def test_a_tb_path_that_is_a_file_is_one_line(tmp_path):
    pytest.importorskip("tensorboard")
    install_cartpole(A, steps=1500)
    out = tmp_path / "runs"
    run_dir = run_path(out, A, "bc", 0)
    run_dir.mkdir(parents=True)
    (run_dir / "tb").write_text("my notes\n")
    proc = run_subprocess(*_eval(A, out, "--steps", "10", *FAST, "--logger", "tensorboard"))
    one_line_failure(proc, "tb is a file, not a folder; move it away")
    assert (run_dir / "tb").read_text() == "my notes\n"


def _mounted(path: Path, size: str) -> bool:
    path.mkdir()
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                          capture_output=True).returncode == 0


@pytest.mark.parametrize("left_kib", [2, 400])  # at the first write; at the checkpoint
def test_a_full_disk_under_tensorboard_is_one_line(left_kib, tmp_path):
    """A real full disk (a small tmpfs; needs root): torch's checkpoint writer used to turn
    it into a RuntimeError traceback."""
    pytest.importorskip("tensorboard")
    disk = tmp_path / "disk"
    if not _mounted(disk, "2m"):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        install_cartpole(A, steps=1500)
        with open(disk / "filler", "wb") as f:
            f.write(b"\0" * (2048 - left_kib) * 1024)
        # The checkpoint (two 256x256 nets and Adam's moments) is about 1 MB.
        proc = run_subprocess(*_eval(A, disk / "runs", "--steps", "10", "--quiet",
                                     "--logger", "tensorboard", algo="dql"))
        one_line_failure(proc, "No space left on device")
    finally:
        subprocess.run(["umount", str(disk)], check=False)
