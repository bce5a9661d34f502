"""`offbench sweep`: a protocol file's cells on the local backend, resumed, retried,
refused when the file is wrong, and equal to `offbench eval` byte for byte."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests._cli import one_line_error, run

CART, GRID = "offbench/cartpole/dqlrnd-v0", "offbench/gridworld/random-v0"
TINY = """\
runs = "runs"
tables = "lb"
algos = ["dql", "bc"]
datasets = ["{a}", "{b}"]
seeds = "0-1"

[settings]
num_updates = 200
eval_every = 100
eval_episodes = 2
hidden = "32,32"
batch_size = 32
"""


def _protocol(tmp_path: Path, text: str = TINY, a: str = CART, b: str = GRID) -> Path:
    path = tmp_path / "protocol.toml"
    path.write_text(text.format(a=a, b=b))
    return path


def _sweep(path: Path, *args: str):
    res = run("sweep", "--protocol", str(path), "--json", "--no-tables", *args)
    doc = json.loads(res.stdout[res.stdout.index("{"):]) if "{" in res.stdout else None
    return res, doc


def _evals(runs: Path) -> dict[str, bytes]:
    return {str(p.relative_to(runs)): p.read_bytes() for p in sorted(runs.glob("*/*/*/evals.jsonl"))}


def test_local_sweep_writes_eval_runs_resumes_and_reruns_nothing(tmp_path):
    path = _protocol(tmp_path)
    res, doc = _sweep(path)
    assert res.exit_code == 0, res.output
    assert [c["status"] for c in doc["cells"]] == ["done"] * 4
    assert doc["seed_updates"] == 4 * 2 * 200 and doc["counts"]["done"] == 4
    runs = tmp_path / "runs"
    first = _evals(runs)
    assert len(first) == 8  # 2 algos x 2 datasets x 2 seeds, the layout `offbench eval` writes
    assert (runs / "offbench__cartpole__dqlrnd-v0" / "bc" / "seed1" / "summary.json").exists()
    # the same algo/dataset/seeds/protocol through `offbench eval`: the same bytes
    ev = tmp_path / "eval"
    res = run("eval", "--algo", "dql", "--dataset", CART, "--seeds", "0-1", "--steps", "200",
              "--eval-every", "100", "--eval-episodes", "2", "--set", "hidden=32,32",
              "--set", "batch_size=32", "--out", str(ev), "--quiet", "--json")
    assert res.exit_code == 0, res.output
    assert _evals(ev) == {k: v for k, v in first.items() if "/dql/" in k and "cartpole" in k}
    # an incomplete run (no summary) is resumed from its checkpoint: one cell, one seed
    (runs / "offbench__gridworld__random-v0" / "dql" / "seed1" / "summary.json").unlink()
    res, doc = _sweep(path)
    assert res.exit_code == 0, res.output
    trained = [c for c in doc["cells"] if c["status"] == "done"]
    assert [(c["algo"], c["dataset"], c["seeds"]) for c in trained] == [("dql", GRID, [1])]
    assert _evals(runs) == first
    # a finished sweep runs no cell and says so
    res = run("sweep", "--protocol", str(path), "--no-tables")
    assert res.exit_code == 0 and "nothing to do: all 4 cell(s) are complete" in res.output


def test_killed_worker_is_retried_and_results_equal_an_uninterrupted_sweep(tmp_path, monkeypatch):
    text = TINY.replace('algos = ["dql", "bc"]', 'algos = ["dql"]').replace(
        "num_updates = 200", "num_updates = 300")
    for name in ("plain", "killed"):
        (tmp_path / name).mkdir()
    plain, killed = _protocol(tmp_path / "plain", text), _protocol(tmp_path / "killed", text)
    res, doc = _sweep(plain)
    assert res.exit_code == 0, res.output
    marker = tmp_path / "killed-once"
    monkeypatch.setenv("OFFBENCH_SWEEP_FAULT", f"kill:dql {GRID} seeds 0-1:{marker}")
    res, doc = _sweep(killed)
    assert res.exit_code == 0, res.output
    assert marker.exists()  # the worker did die mid-cell (after its first progress report)
    cell = next(c for c in doc["cells"] if c["dataset"] == GRID)
    assert cell["status"] == "done" and cell["attempts"] == 2
    assert _evals(tmp_path / "killed" / "runs") == _evals(tmp_path / "plain" / "runs")


def _summaries(runs: Path) -> dict[str, dict]:
    return {str(p.parent.relative_to(runs)): json.loads(p.read_text())
            for p in sorted(runs.glob("*/*/*/summary.json"))}


def _one_dql_cell(tmp_path: Path, num_updates: int) -> tuple[Path, Path]:
    """(plain, other): one dql cell on the grid world, swept uninterrupted into plain."""
    text = TINY.replace('algos = ["dql", "bc"]', 'algos = ["dql"]').replace(
        'datasets = ["{a}", "{b}"]', 'datasets = ["{b}"]').replace(
        "num_updates = 200", f"num_updates = {num_updates}")
    for name in ("plain", "other"):
        (tmp_path / name).mkdir()
    plain, other = _protocol(tmp_path / "plain", text), _protocol(tmp_path / "other", text)
    res, _ = _sweep(plain)
    assert res.exit_code == 0, res.output
    return plain, other


def test_a_retried_cell_resumes_from_the_partial_runs_its_worker_sent(tmp_path, monkeypatch):
    _, other = _one_dql_cell(tmp_path, 300)
    marker = tmp_path / "killed-once"
    monkeypatch.setenv("OFFBENCH_SWEEP_PARTIAL_S", "0")  # a partial at every checkpoint
    monkeypatch.setenv("OFFBENCH_SWEEP_FAULT", f"kill-after-partial:dql {GRID} seeds 0-1:{marker}")
    res, doc = _sweep(other)
    assert res.exit_code == 0, res.output
    assert marker.exists() and doc["cells"][0]["attempts"] == 2
    assert doc["cells"][0]["partials"] >= 3  # updates 100 (before the kill), 200, 300
    # the second attempt started at the first checkpoint (update 100), not from scratch
    assert {s["resumed_from"] for s in _summaries(tmp_path / "other" / "runs").values()} == {100}
    assert _evals(tmp_path / "other" / "runs") == _evals(tmp_path / "plain" / "runs")


def test_a_killed_driver_loses_at_most_the_work_since_the_last_partial(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    _, other = _one_dql_cell(tmp_path, 3000)
    runs = tmp_path / "other" / "runs"
    env = {**os.environ, "OFFBENCH_SWEEP_PARTIAL_S": "0"}
    proc = subprocess.Popen([sys.executable, "-m", "offbench.cli", "sweep", "--protocol",
                             str(other), "--no-tables", "--quiet"], env=env,
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not list(runs.glob("*/dql/seed1/checkpoint.pt")) and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver, its fork server and workers
        proc.wait()
    assert list(runs.glob("*/dql/seed*/checkpoint.pt")), "no partial written in 120 s"
    assert not list(runs.glob("*/*/*/summary.json"))  # killed mid-cell: nothing complete
    res, doc = _sweep(other)
    assert res.exit_code == 0, res.output
    resumed = [s["resumed_from"] for s in _summaries(runs).values()]
    assert len(resumed) == 2 and all(r and r > 0 for r in resumed), resumed
    assert _evals(runs) == _evals(tmp_path / "plain" / "runs")


def test_failing_cell_is_retried_reported_and_the_others_complete(tmp_path, monkeypatch):
    path = _protocol(tmp_path)
    monkeypatch.setenv("OFFBENCH_SWEEP_FAULT", f"fail:{GRID}")
    res = run("sweep", "--protocol", str(path), "--retries", "1", "--no-tables", "--quiet")
    assert res.exit_code == 1
    assert "2 cell(s) failed after 2 attempts" in res.output
    assert "test fault: cannot load offbench/gridworld/random-v0" in res.output
    assert "Traceback" not in res.output
    monkeypatch.delenv("OFFBENCH_SWEEP_FAULT")
    res, doc = _sweep(path, "--retries", "0")  # the fault fixed: only the failed cells run
    assert res.exit_code == 0, res.output
    assert {c["dataset"]: c["status"] for c in doc["cells"]} == {CART: "complete", GRID: "done"}


@pytest.mark.parametrize(("edit", "named"), [
    (lambda t: t.replace('"dql", "bc"', '"dql", "bq"'), "algos"),
    (lambda t: t.replace(GRID, "offbench/gridworld/randm-v0"), "datasets"),
    (lambda t: t.replace('seeds = "0-1"', 'sedes = "0-1"'), "sedes: unknown key. Did you mean 'seeds'?"),
    (lambda t: t.replace("eval_every", "eval_evry"), "settings.eval_evry"),
    (lambda t: t.replace("num_updates = 200", "num_updates = -5"), "settings.num_updates: must be a positive"),
    (lambda t: t + "\n[algo.dql]\nalpha = 1.0\n", "algo.dql.alpha: unknown option of dql"),
    (lambda t: t.replace('seeds = "0-1"', 'seeds = "0-1'), "not valid TOML"),
])
def test_bad_protocol_file_is_one_line_naming_file_and_key(tmp_path, edit, named):
    path = tmp_path / "protocol.toml"
    path.write_text(edit(TINY.format(a=CART, b=GRID)))
    res = run("sweep", "--protocol", str(path), "--dry-run")
    one_line_error(res, named)
    assert str(path) in " ".join(res.output.split()).replace(" ", "") or \
        str(path) in res.output.replace("\n", "")


def test_bad_command_line_overrides_are_refused(tmp_path):
    path = _protocol(tmp_path)
    one_line_error(run("sweep", "--protocol", str(path), "--set", "lrr=1", "--dry-run"),
                   "--set.lrr: unknown option")
    one_line_error(run("sweep", "--protocol", str(path), "--steps", "0", "--dry-run"),
                   "num_updates: must be a positive integer")
    one_line_error(run("sweep", "--protocol", str(tmp_path / "none.toml")), "cannot read protocol")


def test_dry_run_prints_plan_with_rate_source(tmp_path):
    path = _protocol(tmp_path, TINY.replace('"dql", "bc"', '"dql"'))
    res = run("sweep", "--protocol", str(path), "--dry-run", "--workers", "2")
    assert res.exit_code == 0, res.output
    out = " ".join(res.output.split())
    assert "2 cell(s) to run, 0 already complete" in out
    assert "calibration run" in out and "total: 800 seed-updates on 2 worker(s)" in out
    assert "estimated wall time" in out
    assert not (tmp_path / "runs").exists()  # a dry run writes nothing
    assert _sweep(path)[0].exit_code == 0
    res = run("sweep", "--protocol", str(path), "--dry-run", "--json", "--steps", "200")
    plan = json.loads(res.stdout)
    assert plan["cells_to_run"] == 0 and plan["seed_updates"] == 0


def test_grid_points_and_groups_make_distinct_readable_cells(tmp_path):
    from offbench.sweep.protocol import cells_of, load_protocol

    text = TINY + """
[algo.dql]
lr = [0.001, 0.0003]

[[group]]
datasets = ["{b}"]
settings = {{ eval_episodes = 1, target_update = "polyak" }}
"""
    proto = load_protocol(_protocol(tmp_path, text), {"seeds": [0, 1, 2], "sets": {}})
    cells = cells_of(proto)
    assert [(c.algo, c.dataset, c.grid) for c in cells] == [
        ("dql", CART, "lr=0.001"), ("dql", CART, "lr=0.0003"), ("bc", CART, ""),
        ("dql", GRID, "lr=0.001"), ("dql", GRID, "lr=0.0003"), ("bc", GRID, "")]
    grid_dql = cells[3]
    assert grid_dql.settings["target_update"] == "polyak" and grid_dql.settings["eval_episodes"] == 1
    assert "lr" not in cells[2].settings  # [algo.dql] is dql's only
    assert cells[2].settings["eval_episodes"] == 2 and cells[0].settings["lr"] == 0.001
    assert grid_dql.path(tmp_path / "runs", 2) == (tmp_path / "runs@lr=0.001" /
                                                   "offbench__gridworld__random-v0" / "dql" / "seed2")
    assert cells[0].key == f"lr=0.001 dql {CART} seeds 0-2"


def test_sweep_builds_tables_that_leaderboard_build_reproduces(tmp_path):
    """The regeneration in one command: cells, the Q-error table, the leaderboard; then
    `offbench leaderboard build` from the runs gives the same bytes."""
    from offbench.report.leaderboard import build_leaderboards, slug
    from tests._report_fixtures import GRID_DS, write_grid_dataset

    write_grid_dataset()
    text = f"""
runs = "runs"
tables = "lb"
committed = true
algos = ["dql"]
seeds = "0"
[settings]
num_updates = 40
eval_every = 20
eval_episodes = 2
hidden = "32,32"
batch_size = 32
[[group]]
datasets = ["{GRID_DS}"]
qerror = true
settings = {{ target_update = "polyak", eval_episodes = 1 }}
"""
    path = tmp_path / "protocol.toml"
    path.write_text(text)
    res = run("sweep", "--protocol", str(path), "--quiet")
    assert res.exit_code == 0, res.output
    out, base = tmp_path / "lb", slug(GRID_DS)
    made = {n: (out / n).read_bytes() for n in (f"{base}.md", f"{base}.csv", f"{base}.json",
                                                f"{base}.png", "README.md")}
    assert f"{base}-qerror.md".encode() in made["README.md"]
    assert (out / "COMMITTED.md").exists()
    build_leaderboards(tmp_path / "runs", out)
    assert {n: (out / n).read_bytes() for n in made} == made
    # as on a clean clone (committed runs keep no checkpoint): no cell, the Q-error table
    # kept as it is, the rest rebuilt to the same bytes
    for ckpt in (tmp_path / "runs").glob("*/*/*/checkpoint.pt"):
        ckpt.unlink()
    qerror = (out / f"{base}-qerror.md").read_bytes()
    res = run("sweep", "--protocol", str(path), "--quiet")
    assert res.exit_code == 0, res.output
    assert "nothing to do" in res.output and "Q-error tables kept as they were" in res.output
    assert (out / f"{base}-qerror.md").read_bytes() == qerror
    assert {n: (out / n).read_bytes() for n in made} == made


def test_a_dead_workers_scratch_folder_is_removed_and_a_live_ones_kept(tmp_path):
    import os
    import subprocess
    import sys

    from offbench.sweep.cells import SCRATCH_PREFIX, clear_stale_scratch

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    gone = tmp_path / f"{SCRATCH_PREFIX}{dead.stdout.strip()}-abc"
    live = tmp_path / f"{SCRATCH_PREFIX}{os.getpid()}-def"
    other = tmp_path / "someone-elses"
    for folder in (gone, live, other):
        (folder / "runs").mkdir(parents=True)
    clear_stale_scratch(str(tmp_path))
    assert not gone.exists() and live.exists() and other.exists()


def test_cells_train_in_dev_shm_only_when_it_has_room(tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    from offbench.sweep import cells

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(1 << 26, 0, 1 << 26))
    assert cells._scratch_root(tmp_path) is None  # 64 MiB, a container's default: temp folder
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(1 << 34, 0, 1 << 33))
    assert cells._scratch_root(tmp_path) == str(tmp_path)
    assert cells._scratch_root(tmp_path / "missing") is None


def test_a_worker_whose_driver_died_leaves_without_a_traceback():
    import subprocess
    import sys

    code = ("from multiprocessing import Pipe\n"
            "from offbench.engine.local import send as _send\n"
            "driver, worker = Pipe()\n"
            "driver.close()\n"
            "_send(worker, ('progress', 'x' * 100000))\n"
            "raise SystemExit(3)  # not reached: _send leaves with status 0\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert (proc.returncode, proc.stderr) == (0, "")


def test_an_algorithm_table_that_algos_filters_out_is_unused_not_refused(tmp_path):
    from offbench.errors import OffbenchError
    from offbench.sweep.protocol import cells_of, load_protocol

    path = _protocol(tmp_path, TINY + "\n[algo.dql]\nlr = 0.001\n")
    only_bc = load_protocol(path, {"algos": ["bc"], "seeds": [0], "sets": {}})
    assert [c.algo for c in cells_of(only_bc)] == ["bc", "bc"]
    assert "dql" not in only_bc.algo_settings
    stray = _protocol(tmp_path, TINY + "\n[algo.cql]\nlr = 0.001\n")
    with pytest.raises(OffbenchError, match="algo.cql"):
        load_protocol(stray, {"seeds": [0], "sets": {}})  # cql is not in the file's algos
