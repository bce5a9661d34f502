"""The engine's Ray backend on a real local Ray instance (``ray.init(num_cpus=2)``): tasks
on two actors with their ids and progress, an exception as one line and retried, a
killed actor reported as a death and retried, and the per-task costs."""

from __future__ import annotations

import time

import pytest

from offbench.engine import Runner, Task
from tests.test_engine import die_once, fail_until, nap

ray = pytest.importorskip("ray")
engine_ray = pytest.importorskip("offbench.engine.ray")


@pytest.fixture(scope="module")
def ray_instance():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


def _drain(runner: Runner, timeout: float = 120) -> list:
    events, deadline = [], time.monotonic() + timeout
    while runner.busy:
        assert time.monotonic() < deadline, f"timed out; events so far: {events}"
        events += runner.step(0.2)
    return events


def test_tasks_failures_and_a_killed_actor_on_ray(ray_instance, tmp_path):
    tasks = {"slow": (nap, (2.0,)), "fast": (nap, (0.1,)),
             "flaky": (fail_until, (str(tmp_path / "flaky"), 1)),
             "victim": (die_once, (str(tmp_path / "victim"),))}
    backend = engine_ray.RayBackend(2)
    runner = Runner(backend, lambda i, attempt: Task(i, *tasks[i]), retries=1)
    for task_id in tasks:
        runner.add(task_id)
    try:
        events = _drain(runner)
        costs = backend.costs
    finally:
        backend.close()
    assert backend.slots == 2 and ray.is_initialized()  # a Ray it did not start stays up
    done = {e.id: e.data for e in events if e.kind == "done"}
    assert done.keys() == set(tasks)
    assert done["flaky"] == "ok" and done["victim"] == "survived"
    assert done["slow"]["slept"] == 2.0
    failed = {e.id: e for e in events if e.kind == "failed"}
    assert failed.keys() == {"flaky", "victim"}
    assert failed["flaky"].data == "ValueError: attempt 1 has a second line"
    assert not failed["flaky"].died and not failed["flaky"].final
    assert failed["victim"].died and failed["victim"].data.startswith("worker died (Ray actor")
    assert {e.id: e.data for e in events if e.kind == "progress"}["slow"] == {"napping": 2.0}
    # every attempt that returned (the failed one too), not the one whose actor died
    assert costs["tasks"] == 5 and costs["return_s"] is not None
