"""`offbench eval`: tables, JSON, run directories, resume after a real kill, one-line errors."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offbench.runs import read_jsonl, run_path
from tests._agent_fixtures import install_cartpole
from tests._cli import one_line_error, run

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--set", "hidden=32,32", "--set", "batch_size=64", "--quiet"]


@pytest.fixture
def dataset_id():
    return install_cartpole()


def test_eval_writes_a_run_per_seed_and_a_summary_table(dataset_id, tmp_path):
    out = tmp_path / "runs"
    r = run("eval", "--algo", "dql", "--dataset", dataset_id, "--seeds", "0-1", "--steps", "100",
            "--eval-every", "50", "--eval-episodes", "2", "--out", str(out), *FAST)
    assert r.exit_code == 0, r.output
    assert "dql on test/cartpole/heuristic-v0" in r.output and "mean ± std" in r.output
    for seed in (0, 1):
        run_dir = run_path(out, dataset_id, "dql", seed)
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["seed"] == seed and summary["num_updates"] == 100
        config = json.loads((run_dir / "config.json").read_text())
        assert config["config"]["hidden"] == [32, 32] and config["config"]["eval_every"] == 50
        assert len(config["dataset"]["sha256"]) == 64  # the installed file's checksum
        assert [e["update"] for e in read_jsonl(run_dir / "evals.jsonl")] == [50, 100]
        assert f"{summary['final_return']:.1f}" in r.output


def test_eval_json(dataset_id, tmp_path):
    r = run("eval", "--algo", "bc", "--dataset", dataset_id, "--seeds", "0,2", "--steps", "60",
            "--eval-every", "30", "--eval-episodes", "2", "--out", str(tmp_path), "--json", *FAST)
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert [s["seed"] for s in doc["runs"]] == [0, 2]
    finals = [s["final_return"] for s in doc["runs"]]
    assert doc["mean_final_return"] == pytest.approx(sum(finals) / 2)
    norms = [100 * (f - 22.0) / 478.0 for f in finals]
    assert doc["mean_final_normalized"] == pytest.approx(sum(norms) / 2)


def test_dataset_without_reference_scores_prints_raw_returns(tmp_path):
    did = install_cartpole("test/cartpole/norefs-v0", steps=1000, refs=False)
    r = run("eval", "--algo", "bc", "--dataset", did, "--seeds", "0", "--steps", "30",
            "--eval-every", "30", "--eval-episodes", "2", "--out", str(tmp_path), *FAST)
    assert r.exit_code == 0, r.output
    assert "no reference scores: raw returns" in r.output


def test_external_agent_by_module_path(dataset_id, tmp_path):
    r = run("eval", "--algo", "tests._agent_fixtures:ToyAgent", "--dataset", dataset_id,
            "--seeds", "0", "--steps", "40", "--eval-every", "20", "--out", str(tmp_path),
            "--quiet")
    assert r.exit_code == 0, r.output
    assert (run_path(tmp_path, dataset_id, "tests._agent_fixtures:ToyAgent", 0)
            / "summary.json").exists()


def test_list_options_shows_algorithm_fields():
    r = run("eval", "--algo", "diql", "--list-options")
    assert r.exit_code == 0, r.output
    for name in ("rnd_updates", "expectile", "alpha_norm", "batch_size", "tau_polyak"):
        assert name in r.output


def test_help_documents_shared_options():
    r = run("eval", "--help")
    assert r.exit_code == 0
    text = " ".join(r.output.split())
    for name in ("--algo", "--seeds", "--resume", "--set", "batch_size", "eval_episodes"):
        assert name in text


@pytest.mark.parametrize("args, pattern", [
    (["--algo", "dqn"], "unknown algorithm 'dqn'. Did you mean 'dql'?"),
    (["--algo", "dql", "--steps", "0"], "--steps must be a positive integer, got 0"),
    (["--algo", "dql", "--seeds", "one-two"], "--seeds 'one-two': use a range like 0-4"),
    (["--algo", "dql", "--set", "gama=0.9"], "unknown option 'gama' for DQL. Did you mean 'gamma'?"),
    (["--algo", "dql", "--set", "lr"], "--set 'lr': expected key=value"),
    (["--algo", "dql", "--dataset", "test/cartpole/heuristc-v0"], "unknown dataset"),
])
@pytest.mark.usefixtures("without_plugins")  # an installed ddqn would be the closer match
def test_bad_input_is_one_clear_line(args, pattern, dataset_id, tmp_path):
    if "--dataset" not in args:
        args = [*args, "--dataset", dataset_id]
    one_line_error(run("eval", *args, "--out", str(tmp_path), "--quiet"), pattern)


def test_unwritable_out_is_one_clear_line(dataset_id, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    one_line_error(run("eval", "--algo", "dql", "--dataset", dataset_id, "--out",
                       str(blocker / "runs")), "cannot write runs to")
    assert not list(tmp_path.glob("file/*"))


def test_rerun_of_complete_runs_shows_them_and_an_unfinished_one_names_resume(dataset_id,
                                                                          tmp_path):
    args = ["eval", "--algo", "bc", "--dataset", dataset_id, "--seeds", "0-1", "--steps", "20",
            "--eval-every", "20", "--eval-episodes", "1", "--out", str(tmp_path), *FAST]
    first = run(*args)
    assert first.exit_code == 0, first.output
    before = (run_path(tmp_path, dataset_id, "bc", 0) / "metrics.jsonl").read_bytes()
    again = run(*args)
    assert again.exit_code == 0, again.output
    text = " ".join(again.output.split())
    assert "2 of 2 runs were already complete" in text and "add --overwrite" in text
    assert str(run_path(tmp_path, dataset_id, "bc", 0).parent) in text
    finals = [json.loads((run_path(tmp_path, dataset_id, "bc", s) / "summary.json")
                         .read_text())["final_return"] for s in (0, 1)]
    assert all(f"{f:.1f}" in again.output for f in finals)
    assert (run_path(tmp_path, dataset_id, "bc", 0) / "metrics.jsonl").read_bytes() == before
    (run_path(tmp_path, dataset_id, "bc", 1) / "summary.json").unlink()
    one_line_error(run(*args), "holds an unfinished run (checkpoint at update 20); pass --resume")
    assert run(*args, "--resume").exit_code == 0
    assert run(*args, "--overwrite").exit_code == 0
    one_line_error(run(*args, "--set", "lr=1e-3"), "already holds a run with other options")


@pytest.mark.slow
def test_sigint_of_a_two_worker_eval_names_the_resume_command_that_finishes_it(dataset_id,
                                                                               tmp_path):
    """A real SIGINT after both workers checkpointed; the printed command completes the
    runs exactly as an uninterrupted eval does."""
    common = ["--algo", "dql", "--dataset", dataset_id, "--seeds", "0-2", "--steps", "1500",
              "--eval-every", "50", "--eval-episodes", "1", "--workers", "2", *FAST]
    cut = tmp_path / "cut"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "offbench.cli", "eval", *common,
                             "--out", str(cut)], cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ckpts = [run_path(cut, dataset_id, "dql", s) / "checkpoint.pt" for s in (0, 2)]
    deadline = time.monotonic() + 180
    while not all(c.exists() for c in ckpts) and proc.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 3, err
    line = " ".join(err.split())
    assert str(run_path(cut, dataset_id, "dql", 0).parent) in line, line
    command = shlex.split(line.split("continue with: ", 1)[1])
    assert command[:2] == ["offbench", "eval"] and command[-1] == "--resume"
    assert not any((run_path(cut, dataset_id, "dql", s) / "summary.json").exists()
                   for s in range(3))

    done = subprocess.run([sys.executable, "-m", "offbench.cli", *command[1:]], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    r = run("eval", *common, "--out", str(tmp_path / "full"))
    assert r.exit_code == 0, r.output
    for s in range(3):
        a, b = (run_path(tmp_path / d, dataset_id, "dql", s) for d in ("cut", "full"))
        for name in ("metrics.jsonl", "evals.jsonl"):
            assert (a / name).read_bytes() == (b / name).read_bytes(), (s, name)
        assert json.loads((a / "summary.json").read_text())["resumed_from"]


def test_killed_eval_resumes_to_the_same_final_evaluation(dataset_id, tmp_path):
    """A real `offbench eval` process is SIGKILLed after its first checkpoint, then resumed."""
    common = ["--algo", "dql", "--dataset", dataset_id, "--seeds", "0", "--steps", "3000",
              "--eval-every", "100", "--eval-episodes", "2", *FAST]
    cut, full = tmp_path / "cut", tmp_path / "full"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "offbench.cli", "eval", *common,
                             "--out", str(cut)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = run_path(cut, dataset_id, "dql", 0) / "checkpoint.pt"
    deadline = time.monotonic() + 120
    while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    run_dir = ckpt.parent
    assert not (run_dir / "summary.json").exists()

    r = run("eval", *common, "--out", str(cut), "--resume")
    assert r.exit_code == 0, r.output
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["resumed_from"] and summary["resumed_from"] < 3000
    r = run("eval", *common, "--out", str(full))
    assert r.exit_code == 0, r.output
    full_dir = run_path(full, dataset_id, "dql", 0)
    assert read_jsonl(run_dir / "evals.jsonl") == read_jsonl(full_dir / "evals.jsonl")
    assert summary["final_return"] == json.loads(
        (full_dir / "summary.json").read_text())["final_return"]


def test_offbench_console_script_runs_eval(dataset_id, tmp_path):
    proc = subprocess.run(
        ["offbench", "eval", "--algo", "cql", "--dataset", dataset_id, "--seeds", "0",
         "--steps", "50", "--eval-every", "50", "--eval-episodes", "2", "--out", str(tmp_path),
         *FAST], capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    assert "cql on test/cartpole/heuristic-v0" in proc.stdout
    bad = subprocess.run(["offbench", "eval", "--algo", "cqll", "--dataset", dataset_id],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert bad.returncode == 2 and "Did you mean 'cql'" in bad.stderr
    assert "Traceback" not in bad.stderr
