"""Faults of `offbench eval` from the outside: killed parents, concurrent runs, hostile or
damaged resume files, full disks, impossible budgets, grouping of stacked seeds."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from offbench.agents import get_algo, make_config
from offbench.runs import load_checkpoint, read_jsonl, run_path
from offbench.train.loop import train_stacked
from offbench.train.protocol import RunProtocol
from tests._agent_fixtures import cartpole_dataset, install_cartpole
from tests._cli import one_line_error, one_line_failure, run, run_subprocess

ROOT = Path(__file__).resolve().parents[2]
FAST = ["--set", "hidden=16,16", "--set", "batch_size=32", "--quiet"]
SHORT = ["--steps", "40", "--eval-every", "20", "--eval-episodes", "1"]


@pytest.fixture
def dataset_id():
    return install_cartpole(steps=1500)


def _eval(dataset_id, out, *extra, algo="bc", seeds="0"):
    return ["eval", "--algo", algo, "--dataset", dataset_id, "--seeds", seeds, "--out", str(out),
            *FAST, *extra]


def _popen(args):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "offbench.cli", *map(str, args)], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _wait_for(pred, proc, timeout=120):
    deadline = time.monotonic() + timeout
    while not pred():
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in state  # a zombie has stopped; it only waits to be reaped


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True,
                         text=True).stdout
    return [int(p) for p in out.split()]


def _assert_clean_log(run_dir: Path):
    for name in ("evals.jsonl", "metrics.jsonl"):
        updates = [r["update"] for r in read_jsonl(run_dir / name) if "phase" not in r]
        assert updates == sorted(set(updates)), (name, updates)


# item 3 -------------------------------------------------------------------------------

@pytest.mark.slow
def test_sigkilled_eval_takes_its_workers_with_it(dataset_id, tmp_path):
    out = tmp_path / "runs"
    args = _eval(dataset_id, out, "--steps", "20000", "--eval-every", "50", "--eval-episodes",
                 "1", "--workers", "2", algo="dql", seeds="0-1")
    proc = _popen(args)
    ckpts = [run_path(out, dataset_id, "dql", s) / "checkpoint.pt" for s in (0, 1)]
    _wait_for(lambda: all(c.exists() for c in ckpts), proc, timeout=180)
    workers = _children(proc.pid)  # the parent trains one share itself
    assert len(workers) >= 1, workers
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    at = max(load_checkpoint(c)["update"] for c in ckpts)
    deadline = time.monotonic() + 10
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(w) for w in workers), "workers outlived their parent"

    steps = str(at + 100)
    done = run_subprocess(*_eval(dataset_id, out, "--steps", steps, "--eval-every", "50",
                                 "--eval-episodes", "1", "--resume", algo="dql", seeds="0-1"))
    assert done.returncode == 0, done.stderr
    for s in (0, 1):
        run_dir = run_path(out, dataset_id, "dql", s)
        _assert_clean_log(run_dir)
        assert json.loads((run_dir / "summary.json").read_text())["final_update"] == at + 100


def test_a_killed_worker_stops_the_eval_with_one_line_and_resume_completes_it(dataset_id,
                                                                             tmp_path):
    out = tmp_path / "runs"
    common = ["--eval-every", "50", "--eval-episodes", "1", "--workers", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "offbench.cli",
         *_eval(dataset_id, out, "--steps", "20000", *common, algo="dql", seeds="0-1")],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ckpt = run_path(out, dataset_id, "dql", 1) / "checkpoint.pt"  # seed 1: the worker's
    _wait_for(ckpt.exists, proc, timeout=180)
    (worker,) = _children(proc.pid)
    os.kill(worker, signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    text = " ".join(err.split())
    assert proc.returncode == 2 and "Traceback" not in err, err
    assert "worker 1 stopped (exit code -9) before finishing; rerun with --resume" in text
    at = max(load_checkpoint(run_path(out, dataset_id, "dql", s) / "checkpoint.pt")["update"]
             for s in (0, 1))
    assert at < 20000  # the parent stopped its own share too, at a log point
    done = run_subprocess(*_eval(dataset_id, out, "--steps", str(at + 50), *common,
                                 "--resume", algo="dql", seeds="0-1"))
    assert done.returncode == 0, done.stderr
    for s in (0, 1):
        _assert_clean_log(run_path(out, dataset_id, "dql", s))


# item 4 -------------------------------------------------------------------------------

@pytest.mark.slow
def test_second_eval_on_the_same_runs_is_refused_at_once(dataset_id, tmp_path):
    out = tmp_path / "same"
    first = _popen(_eval(dataset_id, out, "--steps", "3000", "--eval-every", "50",
                         "--eval-episodes", "1"))
    metrics = run_path(out, dataset_id, "bc", 0) / "metrics.jsonl"
    _wait_for(metrics.exists, first)
    started = time.monotonic()
    second = run_subprocess(*_eval(dataset_id, out, *SHORT, "--resume", "--set", "lr=1e-3"))
    one_line_failure(second, "is being written by another offbench process")
    assert time.monotonic() - started < 60
    first.send_signal(signal.SIGINT)
    first.wait(timeout=60)
    run_dir = metrics.parent
    _assert_clean_log(run_dir)
    assert json.loads((run_dir / "config.json").read_text())["config"]["lr"] == 3e-4


# item 7 -------------------------------------------------------------------------------

SMALL = {"hidden": (16, 16), "batch_size": 32, "rnd_updates": 10, "rnd_hidden": (16,)}
PROTOCOL = RunProtocol(num_updates=40, eval_every=20, eval_episodes=2, log_every=10)


def _configs(algo, seeds):
    cls = get_algo(algo)
    names = {f.name for f in dataclasses.fields(cls.Config)}
    base = make_config(cls, {k: v for k, v in SMALL.items() if k in names})
    return [dataclasses.replace(PROTOCOL.apply_to(base), seed=s) for s in seeds]


def _files(run_dir: Path):
    ckpt = load_checkpoint(run_dir / "checkpoint.pt")
    return ((run_dir / "metrics.jsonl").read_bytes(), (run_dir / "evals.jsonl").read_bytes(),
            ckpt["agent"], ckpt["generator"])


def _same_state(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same_state(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same_state(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.parametrize("algo", ["dql", "cql", "iql", "diql", "bc", "bcq"])
def test_a_seed_is_the_same_in_every_stack_size(algo, tmp_path):
    """Training, evaluations and checkpoints of a seed alone and in stacks of 2, 4 and 5."""
    ds = cartpole_dataset(steps=1500)
    by_seed: dict[int, list] = {}
    for stack in ((0,), (4,), (0, 1), (0, 1, 2, 3), (0, 1, 2, 3, 4)):
        dirs = [tmp_path / f"stack{len(stack)}-{stack[0]}" / str(s) for s in stack]
        train_stacked(algo, ds, _configs(algo, stack), dirs, PROTOCOL, quiet=True)
        for s, d in zip(stack, dirs, strict=True):
            by_seed.setdefault(s, []).append(_files(d))
    for seed, found in by_seed.items():
        ref = found[0]
        for got in found[1:]:
            assert got[0] == ref[0], (seed, "metrics")
            assert got[1] == ref[1], (seed, "evals")
            assert _same_state(got[2], ref[2]) and torch.equal(got[3], ref[3]), (seed, "state")
    assert by_seed[0][0][0] != by_seed[1][0][0]  # seeds are different runs, not one copied


KILL_BETWEEN_SAVES = """
import os, signal, sys
from offbench.runs import group
real, count = group.save_checkpoint, [0]
def dying(path, state):
    count[0] += 1
    if count[0] == 4:  # seed 0 and 1 saved at 20, seed 0 saved at 40: die before seed 1
        os.kill(os.getpid(), signal.SIGKILL)
    real(path, state)
group.save_checkpoint = dying
sys.argv = ["offbench", *sys.argv[1:]]
from offbench.cli import main
main()
"""


@pytest.mark.slow
def test_kill_between_stacked_checkpoints_resumes_to_the_same_runs(dataset_id, tmp_path):
    args = _eval(dataset_id, tmp_path / "cut", *SHORT, "--workers", "1", "--stack-seeds", "on",
                 algo="iql", seeds="0-1")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", KILL_BETWEEN_SAVES, *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    at = [load_checkpoint(run_path(tmp_path / "cut", dataset_id, "iql", s) / "checkpoint.pt")
          ["update"] for s in (0, 1)]
    assert at == [40, 20]
    assert run(*args, "--resume").exit_code == 0
    assert run(*_eval(dataset_id, tmp_path / "full", *SHORT, "--workers", "1", algo="iql",
                      seeds="0-1")).exit_code == 0
    for s in (0, 1):
        a, b = (run_path(tmp_path / d, dataset_id, "iql", s) for d in ("cut", "full"))
        for name in ("metrics.jsonl", "evals.jsonl"):
            assert (a / name).read_bytes() == (b / name).read_bytes(), (s, name)


# item 12 ------------------------------------------------------------------------------

class _Payload:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))  # unpickling this creates a file


def _incomplete_run(dataset_id, out):
    """A run stopped at its checkpoint at update 20 of 40; returns its folder."""
    assert run(*_eval(dataset_id, out, "--steps", "20", "--eval-every", "20",
                      "--eval-episodes", "1")).exit_code == 0
    run_dir = run_path(out, dataset_id, "bc", 0)
    (run_dir / "summary.json").unlink()
    return run_dir


def test_a_checkpoint_that_runs_code_is_refused(dataset_id, tmp_path):
    run_dir = _incomplete_run(dataset_id, tmp_path / "r")
    marker = tmp_path / "pwned"
    ckpt = load_checkpoint(run_dir / "checkpoint.pt")
    torch.save({**ckpt, "agent": _Payload(str(marker))}, run_dir / "checkpoint.pt")
    one_line_error(run(*_eval(dataset_id, tmp_path / "r", *SHORT, "--resume")),
                   "weights-only checkpoint")
    assert not marker.exists()


# item 16 ------------------------------------------------------------------------------

def _string_update(run_dir):
    ckpt = load_checkpoint(run_dir / "checkpoint.pt")
    torch.save({**ckpt, "update": "20"}, run_dir / "checkpoint.pt")


def _no_agent(run_dir):
    ckpt = load_checkpoint(run_dir / "checkpoint.pt")
    del ckpt["agent"]
    torch.save(ckpt, run_dir / "checkpoint.pt")


def _garbage_evals(run_dir):
    (run_dir / "evals.jsonl").write_text("garbage\n{\"update\": 20}\n")


def _truncated(run_dir):
    data = (run_dir / "checkpoint.pt").read_bytes()
    (run_dir / "checkpoint.pt").write_bytes(data[: len(data) // 2])


@pytest.mark.parametrize("damage, pattern", [
    (_string_update, "wrong 'update'"), (_no_agent, "wrong 'agent'"),
    (_garbage_evals, "line 1 is not a run record"), (_truncated, "weights-only checkpoint"),
])
def test_damaged_resume_files_are_one_line(damage, pattern, dataset_id, tmp_path):
    run_dir = _incomplete_run(dataset_id, tmp_path / "r")
    damage(run_dir)
    result = run(*_eval(dataset_id, tmp_path / "r", *SHORT, "--resume"))
    one_line_error(result, pattern)
    assert "--overwrite" in result.output and not (run_dir / "summary.json").exists()
    assert run(*_eval(dataset_id, tmp_path / "r", *SHORT, "--overwrite")).exit_code == 0


# item 14 ------------------------------------------------------------------------------

FULL_DISK = """
import errno, sys, torch
real = torch.save
def save(obj, f, *a, **k):
    if isinstance(obj, dict) and obj.get("update") == 40:
        f.write(b"half a checkpoint")
        raise OSError(errno.ENOSPC, "No space left on device")
    real(obj, f, *a, **k)
torch.save = save
sys.argv = ["offbench", *sys.argv[1:]]
from offbench.cli import main
main()
"""


def test_full_disk_at_a_checkpoint_is_one_line_and_keeps_the_last_one(dataset_id, tmp_path):
    args = _eval(dataset_id, tmp_path / "r", *SHORT)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", FULL_DISK, *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=180)
    one_line_failure(proc, "No space left on device")
    run_dir = run_path(tmp_path / "r", dataset_id, "bc", 0)
    assert load_checkpoint(run_dir / "checkpoint.pt")["update"] == 20
    assert not [p for p in run_dir.iterdir() if p.name.endswith(".tmp")]
    assert run(*args, "--resume").exit_code == 0


# item 15 ------------------------------------------------------------------------------

def test_a_huge_seed_range_is_refused_before_any_folder(dataset_id, tmp_path):
    one_line_error(run(*_eval(dataset_id, tmp_path / "r", *SHORT, seeds="0-100000")),
                   "more than 1000")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("sets, pattern", [
    (["batch_size=1000000000"], "batch_size"),  # past the option's own bound
    (["batch_size=65536", "hidden=16384,16384,16384,16384"], "GiB of memory"),  # estimate
])
def test_a_run_that_cannot_fit_in_memory_is_refused_before_allocating(sets, pattern, dataset_id,
                                                                     tmp_path):
    started = time.monotonic()
    flags = [x for kv in sets for x in ("--set", kv)]
    one_line_error(run(*_eval(dataset_id, tmp_path / "r", *SHORT, *flags)), pattern)
    assert time.monotonic() - started < 30
    assert not list((tmp_path / "r").glob("*/*/seed0"))


# item 17 ------------------------------------------------------------------------------

@pytest.mark.parametrize("where", ["file", "under-file"])
def test_an_unwritable_out_is_refused_before_any_work(where, dataset_id, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = blocker if where == "file" else blocker / "runs"
    one_line_error(run(*_eval(dataset_id, out, *SHORT)), "cannot write runs to")
    assert blocker.read_text() == "x"


# item 18 ------------------------------------------------------------------------------

def test_a_dead_writers_temp_files_go_and_a_live_ones_stay(dataset_id, tmp_path):
    run_dir = _incomplete_run(dataset_id, tmp_path / "r")
    dead = subprocess.Popen(["true"])
    dead.wait()
    live = subprocess.Popen(["sleep", "60"])
    try:
        stale = run_dir / f".checkpoint.pt.{dead.pid}.0123abcd.tmp"
        busy = run_dir / f".checkpoint.pt.{live.pid}.0123abcd.tmp"
        for p in (stale, busy):
            p.write_bytes(b"partial")
        assert run(*_eval(dataset_id, tmp_path / "r", *SHORT, "--resume")).exit_code == 0
        assert not stale.exists() and busy.exists()
    finally:
        live.kill()
        live.wait()
    shutil.rmtree(tmp_path / "r")
