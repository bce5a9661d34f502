"""`offbench sweep --backend ray` on a real local Ray instance (``ray.init(num_cpus=2)``,
started once for the module): the same bytes as the local backend, a killed actor
retried, a finished sweep left alone, and the one-line errors (Ray missing, no cluster)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests._cli import one_line_error, one_line_failure, run, run_subprocess
from tests.test_sweep import GRID, _protocol, _sweep

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def ray_instance():
    """One Ray for the module (its start-up costs seconds); the backend uses it as it is
    and leaves it running."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny protocol (2 algos x 2 datasets x 2 seeds, 200 updates) on the local
    backend: every run's JSONL bytes, the numbers the Ray runs must equal."""
    folder = tmp_path_factory.mktemp("local")
    with pytest.MonkeyPatch.context() as mp:  # the per-test homes are not set up yet here
        mp.setenv("OFFBENCH_HOME", str(folder / "home"))
        mp.setenv("MINARI_DATASETS_PATH", str(folder / "minari"))
        res, doc = _sweep(_protocol(folder), "--workers", "2")
    assert res.exit_code == 0, res.output
    assert doc["counts"]["done"] == 4
    return _logs(folder / "runs")


def _logs(runs: Path) -> dict[str, bytes]:
    return {str(p.relative_to(runs)): p.read_bytes()
            for name in ("evals.jsonl", "metrics.jsonl") for p in runs.glob(f"*/*/*/{name}")}


@pytest.mark.slow
def test_ray_gives_the_local_bytes_and_a_rerun_runs_no_cell(tmp_path, ray_instance, reference,
                                                            monkeypatch):
    path = _protocol(tmp_path)
    # partial run files at every checkpoint, through the inbox: they change no byte
    monkeypatch.setenv("OFFBENCH_SWEEP_PARTIAL_S", "0")
    res, doc = _sweep(path, "--backend", "ray", "--workers", "2")
    assert res.exit_code == 0, res.output
    assert [c["status"] for c in doc["cells"]] == ["done"] * 4
    assert len(reference) == 16 and _logs(tmp_path / "runs") == reference
    costs = doc["backend_costs"]
    assert costs["cells"] == 4 and costs["datasets_put"] == 2  # each dataset put once
    assert 2 <= costs["ships"] <= 4  # an actor fetches a dataset once, then keeps it
    assert len(doc["worker_startup_s"]) == 2  # one actor per slot, kept across cells

    from offbench.sweep import ray as ray_backend

    def no_backend(*args, **kwargs):
        raise AssertionError("a finished sweep started a Ray backend")

    monkeypatch.setattr(ray_backend.RayBackend, "__init__", no_backend)
    res, doc = _sweep(path, "--backend", "ray")
    assert res.exit_code == 0, res.output
    assert doc["nothing_to_do"] and doc["counts"] == {
        "complete": 4, "done": 0, "failed": 0, "queued": 0, "running": 0}


def test_a_killed_actor_is_retried_and_the_results_equal_the_uninterrupted(
        tmp_path, ray_instance, reference, monkeypatch):
    marker = tmp_path / "killed-once"
    monkeypatch.setenv("OFFBENCH_SWEEP_FAULT", f"kill:dql {GRID} seeds 0-1:{marker}")
    res, doc = _sweep(_protocol(tmp_path), "--backend", "ray", "--workers", "2")
    assert res.exit_code == 0, res.output
    assert marker.exists()  # the actor did SIGKILL itself mid-cell
    by_key = {c["key"]: c for c in doc["cells"]}
    killed = by_key[f"dql {GRID} seeds 0-1"]
    assert killed["status"] == "done" and killed["attempts"] == 2
    assert all(c["attempts"] == 1 for k, c in by_key.items() if c is not killed)
    assert _logs(tmp_path / "runs") == reference


def test_missing_ray_is_the_pip_line(tmp_path, monkeypatch):
    monkeypatch.delitem(sys.modules, "offbench.sweep.ray", raising=False)
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails
    one_line_error(run("sweep", "--protocol", str(_protocol(tmp_path)), "--backend", "ray",
                       "--quiet"), "pip install 'offbench[ray]'")
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_an_address_with_no_cluster_is_one_line(tmp_path):
    """A fresh process (no Ray initialized): Ray Client to a port nobody listens on."""
    import socket

    with socket.socket() as s:  # a free port, closed again
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = run_subprocess("sweep", "--protocol", _protocol(tmp_path), "--backend", "ray",
                          "--address", f"ray://127.0.0.1:{port}", "--quiet",
                          env={"RAY_CLIENT_INITIAL_CONNECTION_TIMEOUT_S": "1",
                               "RAY_CLIENT_MAX_CONNECTION_TIMEOUT_S": "1"})
    one_line_failure(proc, f"cannot join the Ray cluster at ray://127.0.0.1:{port}")
    res = run("sweep", "--protocol", str(_protocol(tmp_path)), "--backend", "ray",
              "--address", "localhost:6379", "--quiet")
    one_line_error(res, "--address 'localhost:6379': give auto")
