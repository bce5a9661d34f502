"""The execution layer on its own (:mod:`offbench.engine`): tasks on two local workers,
results as they complete, failures as one line and retried, a killed worker reported as
dead and retried, and no worker outliving its parent (SIGTERM, SIGINT, SIGKILL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from offbench.engine import LocalBackend, Runner, Task
from offbench.errors import OffbenchError

ROOT = Path(__file__).resolve().parents[1]


# tasks: module-level, so that a worker can import them by name ----------------------

def nap(seconds: float, report) -> dict:
    report({"napping": seconds})
    time.sleep(seconds)
    return {"slept": seconds, "pid": os.getpid()}


def fail_until(marker: str, times: int, report) -> str:
    """Raise the first ``times`` calls (counted in ``marker``), then succeed."""
    path = Path(marker)
    count = int(path.read_text()) if path.exists() else 0
    path.write_text(str(count + 1))
    if count < times:
        raise ValueError(f"attempt {count + 1}\nhas a second line")
    return "ok"


def die_once(marker: str, report) -> str:
    """SIGKILL this worker the first time (a worker killed mid-task), then succeed."""
    path = Path(marker)
    if not path.exists():
        path.write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return "survived"


def _drain(runner: Runner, timeout: float = 60) -> list:
    events, deadline = [], time.monotonic() + timeout
    while runner.busy:
        assert time.monotonic() < deadline, f"timed out; events so far: {events}"
        events += runner.step(0.2)
    return events


def _runner(tasks: dict, retries: int = 0, method: str = "fork") -> tuple[Runner, LocalBackend]:
    backend = LocalBackend(2, method)
    runner = Runner(backend, lambda i, attempt: Task(i, *tasks[i]), retries)
    for task_id in tasks:
        runner.add(task_id)
    return runner, backend


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in state  # a zombie has stopped; it only waits to be reaped


# ------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["fork", "forkserver"])
def test_two_workers_return_results_as_they_complete_with_their_ids(method):
    runner, backend = _runner({"slow": (nap, (1.5,)), "fast": (nap, (0.1,)),
                               "third": (nap, (0.2,))}, method=method)
    try:
        events = _drain(runner)
    finally:
        backend.close()
    done = [(e.id, e.data["slept"]) for e in events if e.kind == "done"]
    # both start at once; the third waits for a free worker, still ends before "slow"
    assert done == [("fast", 0.1), ("third", 0.2), ("slow", 1.5)]
    assert len({e.data["pid"] for e in events if e.kind == "done"}) == 2
    assert [e.id for e in events if e.kind == "submitted"] == ["slow", "fast", "third"]
    assert {e.id: e.data for e in events if e.kind == "progress"} == {
        "slow": {"napping": 1.5}, "fast": {"napping": 0.1}, "third": {"napping": 0.2}}


def test_an_exception_is_one_line_and_retried_up_to_n_times(tmp_path):
    flaky, broken = str(tmp_path / "flaky"), str(tmp_path / "broken")
    runner, backend = _runner({"flaky": (fail_until, (flaky, 1)),
                               "broken": (fail_until, (broken, 99))}, retries=2)
    try:
        events = _drain(runner)
    finally:
        backend.close()
    failed = [(e.id, e.data, e.final) for e in events if e.kind == "failed"]
    assert ("flaky", "ValueError: attempt 1 has a second line", False) in failed
    assert [f for f in failed if f[0] == "broken"] == [
        ("broken", f"ValueError: attempt {n} has a second line", n == 3) for n in (1, 2, 3)]
    assert [(e.id, e.data) for e in events if e.kind == "done"] == [("flaky", "ok")]
    assert Path(broken).read_text() == "3"  # 1 + retries attempts, no more
    failure = next(e for e in events if e.kind == "failed")
    assert isinstance(failure.error, ValueError) and "Traceback" in failure.detail


def test_a_worker_killed_mid_task_is_a_death_and_the_task_is_retried(tmp_path):
    runner, backend = _runner({"victim": (die_once, (str(tmp_path / "m"),)),
                               "bystander": (nap, (0.1,))}, retries=1)
    first = list(backend.pids)
    try:
        events = _drain(runner)
        assert len(backend.pids) == 2 and backend.pids != first  # replaced, still two
    finally:
        backend.close()
    death = next(e for e in events if e.kind == "failed")
    assert (death.id, death.died, death.exitcode, death.final) == ("victim", True, -9, False)
    assert death.data.endswith("died (signal 9) while running this task")
    assert {e.id: e.data for e in events if e.kind == "done"}["victim"] == "survived"


def test_workers_that_die_at_start_up_are_one_error():
    backend = LocalBackend(1, "fork", init=os._exit, init_args=(3,),
                           startup_error="broken workers ({how})")
    try:
        with pytest.raises(OffbenchError, match=r"broken workers \(exit code 3\)"):
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                backend.poll(0.2)
    finally:
        backend.close()


_PARENT = textwrap.dedent("""
    import sys, time
    from offbench.engine import LocalBackend, Runner, Task
    from tests.test_engine import nap
    backend = LocalBackend(2, sys.argv[1])
    runner = Runner(backend, lambda i, attempt: Task(i, nap, (120,)))
    runner.add("a"); runner.add("b")
    try:
        started = 0
        while started < 2:
            started += sum(e.kind == "started" for e in runner.step(0.2))
        print(*backend.pids, flush=True)
        while True:
            runner.step(0.2)
    except KeyboardInterrupt:
        backend.close()
        print("interrupted", flush=True)
        sys.exit(130)
""")


def _parent(method: str) -> tuple[subprocess.Popen, list[int]]:
    proc = subprocess.Popen([sys.executable, "-c", _PARENT, method], cwd=ROOT,
                            stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2 and all(_alive(p) for p in pids)
    return proc, pids


def _gone_within(pids: list[int], seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while any(_alive(p) for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
@pytest.mark.parametrize("method", ["fork", "forkserver"])
def test_workers_die_with_their_parent(how, method):
    proc, pids = _parent(method)
    proc.send_signal(how)
    assert proc.wait(30) == -how
    assert _gone_within(pids, 5), [p for p in pids if _alive(p)]


def test_sigint_stops_the_workers_and_tells_the_caller():
    proc, pids = _parent("fork")
    os.kill(proc.pid, signal.SIGINT)  # the parent alone: workers ignore Ctrl-C anyway
    out, _ = proc.communicate(timeout=30)
    assert (proc.returncode, out.strip()) == (130, "interrupted")
    assert not any(_alive(p) for p in pids)  # close() joined them: none left to reap
