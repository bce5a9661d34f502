"""Reports never crash on bad run files (issue 25): every report command reads runs through
one strict reader (:mod:`offbench.runs.schema`), lists a damaged run as excluded with
its folder and reason, reports the rest and exits 1; never a traceback.

One small board of real runs (dql and iql x 6 seeds, a few updates on a synthetic grid
world, so ``qerror`` has checkpoints to score) is trained once. Each fault class (wrong
types, NaN/inf, missing keys, truncated lines, huge numbers, path-like ids) damages one
copy of it, one fault per run, and every command runs on that copy as a real process.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from offbench.report.leaderboard import check_writable
from offbench.report.runs_index import scan_runs
from tests._cli import one_line_failure, run_subprocess
from tests._report_fixtures import GRID_DS, write_grid_dataset

ALGOS = ("dql", "iql")
SEEDS = range(6)
FOLDER = "test__gridworld__partial-v0"
SETTINGS = {"num_updates": 20, "eval_every": 10, "eval_episodes": 1, "hidden": "16",
            "batch_size": 16}

Edit = Callable[[Path], None]


def _json(name: str, change: Callable[[dict], None]) -> Edit:
    def edit(run: Path) -> None:
        doc = json.loads((run / name).read_text())
        change(doc)
        (run / name).write_text(json.dumps(doc))  # NaN and Infinity as Python writes them
    return edit


_DROP = object()


def _last_eval(key: str, value=_DROP) -> Edit:
    """Set (or drop) one field of the final evaluation."""
    def edit(run: Path) -> None:
        lines = (run / "evals.jsonl").read_text().splitlines()
        last = json.loads(lines[-1])
        if value is _DROP:
            del last[key]
        else:
            last[key] = value
        (run / "evals.jsonl").write_text("\n".join([*lines[:-1], json.dumps(last)]) + "\n")
    return edit


def _raw(name: str, change: Callable[[str], str]) -> Edit:
    def edit(run: Path) -> None:
        (run / name).write_text(change((run / name).read_text()))
    return edit


def _set(*path_value) -> Callable[[dict], None]:
    *keys, value = path_value

    def change(doc: dict) -> None:
        for k in keys[:-1]:
            doc = doc[k]
        doc[keys[-1]] = value
    return change


def _drop(*keys) -> Callable[[dict], None]:
    def change(doc: dict) -> None:
        for k in keys[:-1]:
            doc = doc[k]
        del doc[keys[-1]]
    return change


def _cut_last_line(text: str) -> str:
    return text[:-1][: -len(text[:-1].rsplit("\n", 1)[-1]) // 2]


# class -> [(fault id, edit, words the exclusion reason holds)]
FAULTS: dict[str, list[tuple[str, Edit, str]]] = {
    "wrong-types": [
        ("string-mean-return", _last_eval("mean_return", "12.5"), "mean_return is '12.5'"),
        ("list-config-config", _json("config.json", _set("config", [1, 2])), "config is [1, 2]"),
        ("string-seed", _json("config.json", _set("config", "seed", "1")), "seed is '1'"),
        ("bool-num-updates", _json("summary.json", _set("num_updates", True)),
         "num_updates is True"),
        ("string-reference-score", _json("config.json", _set("dataset", "ref_min_score", "0")),
         "ref_min_score is '0'"),
        ("list-summary", _raw("summary.json", lambda t: "[1, 2]\n"), "summary.json is [1, 2]"),
    ],
    "nan-inf": [
        ("nan-final-eval", _last_eval("mean_return", math.nan), "mean_return is nan"),
        ("inf-normalized", _last_eval("normalized", math.inf), "normalized is inf"),
        ("nan-return", _last_eval("returns", [math.nan]), "returns is nan"),
        ("inf-wall-time", _json("summary.json", _set("wall_time_s", -math.inf)),
         "wall_time_s is -inf"),
    ],
    "missing-keys": [
        ("no-mean-return", _last_eval("mean_return"), "mean_return is None"),
        ("null-mean-return", _last_eval("mean_return", None), "mean_return is None"),
        ("no-algo", _json("config.json", _drop("algo")), "algo is None"),
        ("no-status", _json("summary.json", _drop("status")), "summary status is None"),
        ("no-update", _raw("evals.jsonl", lambda t: t.replace('"update"', '"step"', 1)),
         "update is None"),
    ],
    "truncated": [
        ("evals-last-line-cut", _raw("evals.jsonl", _cut_last_line), "last line is cut off"),
        ("metrics-last-line-cut", _raw("metrics.jsonl", _cut_last_line),
         "metrics.jsonl: the last line is cut off"),
        ("config-cut", _raw("config.json", lambda t: t[: len(t) // 2]),
         "config.json is not valid JSON"),
        ("summary-cut", _raw("summary.json", lambda t: t[: len(t) // 2]),
         "summary.json is not valid JSON"),
        ("evals-last-line-lost", _raw("evals.jsonl", lambda t: t.rsplit("\n", 2)[0] + "\n"),
         "the last evaluation is at update 10"),
        ("evals-junk-line", _raw("evals.jsonl", lambda t: "{not json\n" + t),
         "evals.jsonl line 1 is not valid JSON"),
    ],
    "huge-numbers": [
        ("huge-mean-return", _last_eval("mean_return", 1e300), "mean_return is 1e+300"),
        ("overflowing-int-return", _raw("evals.jsonl", lambda t: re.sub(
            r'"mean_return": [^,]+', '"mean_return": 1' + "0" * 400, t)), "not a number from"),
        ("huge-seed", _json("config.json", _set("config", "seed", 10**30)), "seed is"),
        ("huge-num-updates", _json("summary.json", _set("num_updates", 10**20)),
         "num_updates is 100000000000000000000"),
        ("huge-eval-episodes", _json("config.json", _set("protocol", "eval_episodes", 10**9)),
         "eval_episodes is 1000000000"),
    ],
    "path-ids": [
        ("dotdot-dataset", _json("config.json", _set("dataset", "id", "../../etc/x-v0")),
         "segment '..' is not allowed"),
        ("dotdot-algo", _json("config.json", _set("algo", "../dql")),
         "algo '../dql' is not an algorithm name"),
        ("absolute-dataset", _json("config.json", _set("dataset", "id", "/etc/passwd-v0")),
         "an absolute path"),
        ("other-folders-dataset", _json("config.json", _set("dataset", "id", "test/other-v0")),
         "whose folder is test__other-v0"),
    ],
}
CLASSES = list(FAULTS)
# Each command as a process per class: the class holding the crashes issue 25 found runs in
# the fast tier, the others (a few minutes on a loaded 2-core machine) in the slow one.
FAST_CLASS = "wrong-types"
PROCESS_CLASSES = [pytest.param(c, marks=() if c == FAST_CLASS else pytest.mark.slow)
                   for c in CLASSES]


def _victim(k: int) -> tuple[str, int]:
    """Fault k of a class damages this run: seeds 1-3 of both algorithms, so seeds 0, 4
    and 5 of each stay good."""
    return ALGOS[k % 2], 1 + k // 2


def _damage(runs: Path, cls: str) -> dict[str, str]:
    """Apply one class's faults, one per run; returns run folder -> expected reason."""
    expected = {}
    for k, (_, edit, words) in enumerate(FAULTS[cls]):
        algo, seed = _victim(k)
        rel = f"{FOLDER}/{algo}/seed{seed}"
        edit(runs / rel)
        expected[rel] = words
    return expected


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """(OFFBENCH_HOME with the grid dataset, a runs folder of 2 algorithms x 6 seeds)."""
    from offbench.train import TrainRequest, run_seeds

    root = tmp_path_factory.mktemp("bad-run-files")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("OFFBENCH_HOME", str(root / "home"))
        write_grid_dataset()
        for algo in ALGOS:
            run_seeds(TrainRequest.build(algo, GRID_DS, SEEDS, root / "runs", dict(SETTINGS),
                                         quiet=True))
    return root / "home", root / "runs"


@pytest.fixture
def board(trained, tmp_path, monkeypatch) -> Path:
    """A fresh copy of the trained runs, under the trained OFFBENCH_HOME."""
    home, runs = trained
    monkeypatch.setenv("OFFBENCH_HOME", str(home))
    shutil.copytree(runs, tmp_path / "runs")
    return tmp_path / "runs"


ALL_FAULTS = [(cls, k) for cls in CLASSES for k in range(len(FAULTS[cls]))]


@pytest.mark.parametrize("cls, k", ALL_FAULTS,
                         ids=[FAULTS[c][k][0] for c, k in ALL_FAULTS])
def test_the_strict_reader_excludes_each_fault_with_its_reason(board, cls, k):
    """In process, one fault at a time: exactly that run is excluded, for that reason."""
    _, edit, words = FAULTS[cls][k]
    algo, seed = _victim(k)
    edit(board / FOLDER / algo / f"seed{seed}")
    index = scan_runs(board)
    assert [(e.path, e.damaged) for e in index.excluded] == [
        (f"{FOLDER}/{algo}/seed{seed}", True)]
    assert words in index.excluded[0].reason, index.excluded[0].reason
    assert len(index.runs) == len(ALGOS) * len(SEEDS) - 1


def _assert_reported(proc, expected: dict[str, str], good: list[str]) -> None:
    """Exit 1, no traceback, every bad run named with its reason, one stderr line."""
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "Traceback" not in out, out
    flat = " ".join(out.split())
    for rel, words in expected.items():
        assert f"excluded {rel}:" in flat, (rel, out)
        assert " ".join(words.split()) in flat, (words, out)
    for text in good:
        assert text in flat, (text, out)
    assert f"{len(expected)} run(s) excluded" in " ".join(proc.stderr.split()), proc.stderr


def _good_seeds(expected: dict[str, str]) -> dict[str, list[int]]:
    bad = set(expected)
    return {a: [s for s in SEEDS if f"{FOLDER}/{a}/seed{s}" not in bad] for a in ALGOS}


@pytest.mark.parametrize("cls", PROCESS_CLASSES)
def test_leaderboard_build_lists_bad_runs_and_builds_the_rest(board, tmp_path, cls):
    expected = _damage(board, cls)
    out = tmp_path / "lb"
    proc = run_subprocess("leaderboard", "build", "--runs", board, "--out", out, "--no-curves")
    _assert_reported(proc, expected, [f"from {len(ALGOS) * len(SEEDS) - len(expected)} run(s)"])
    table = json.loads((out / f"{FOLDER}.json").read_text())
    assert {r["algo"]: r["seeds"] for r in table["rows"]} == _good_seeds(expected)
    assert sorted(e["path"] for e in table["excluded"]) == sorted(expected)
    readme = (out / "README.md").read_text()
    assert all(f"`{rel}`" in readme for rel in expected)
    assert (out / "site" / "index.html").is_file()


@pytest.mark.parametrize("cls", PROCESS_CLASSES)
def test_compare_lists_bad_runs_and_compares_the_rest(board, cls):
    expected = _damage(board, cls)
    proc = run_subprocess("compare", "--algos", ",".join(ALGOS), "--runs", board,
                          "--datasets", GRID_DS)
    good = _good_seeds(expected)
    _assert_reported(proc, expected, ["P(A > B)", *(f"│ {a} │ {len(s)} │" for a, s in
                                                    good.items())])


@pytest.mark.parametrize("cls", PROCESS_CLASSES)
def test_qerror_lists_bad_runs_and_scores_the_rest(board, tmp_path, cls):
    expected = _damage(board, cls)
    out = tmp_path / "q"
    proc = run_subprocess("qerror", "--algos", ",".join(ALGOS), "--seeds", "0-5", "--runs",
                          board, "--out", out, "--dataset", GRID_DS, "--no-train",
                          "--no-figure", "--no-maps")
    _assert_reported(proc, expected, ["Q error on"])
    doc = json.loads((out / f"{FOLDER}-qerror.json").read_text())
    assert {r["algo"]: r["seeds"] for r in doc["rows"]} == _good_seeds(expected)
    assert sorted(e["path"] for e in doc["excluded"]) == sorted(expected)


SWEEP = f"""\
runs = "runs"
tables = "lb"
algos = {json.dumps(list(ALGOS))}
datasets = ["{GRID_DS}"]
seeds = "0-5"

[settings]
{chr(10).join(f'{k} = {json.dumps(v)}' for k, v in SETTINGS.items())}
"""


@pytest.mark.parametrize("cls", PROCESS_CLASSES)
def test_sweep_table_step_lists_bad_runs_and_trains_nothing(board, cls):
    """Every cell is complete, so the sweep only builds its tables: a damaged run is kept
    as it is (never trained over) and listed."""
    expected = _damage(board, cls)
    (board.parent / "protocol.toml").write_text(SWEEP)
    before = {p: p.read_bytes() for p in board.rglob("*") if p.is_file()}
    proc = run_subprocess("sweep", "--protocol", board.parent / "protocol.toml", "--quiet")
    _assert_reported(proc, expected, ["nothing to do"])
    table = json.loads((board.parent / "lb" / f"{FOLDER}.json").read_text())
    assert {r["algo"]: r["seeds"] for r in table["rows"]} == _good_seeds(expected)
    assert {p: p.read_bytes() for p in board.rglob("*") if p.is_file()} == before


def test_out_on_a_pseudo_file_system_is_one_line(board):
    proc = run_subprocess("leaderboard", "build", "--runs", board, "--out", "/proc/offbench-x")
    one_line_failure(proc, "--out /proc/offbench-x cannot be created")


def test_check_writable_names_the_folder(tmp_path):
    with pytest.raises(Exception, match="cannot be created"):
        check_writable(Path("/proc/offbench-y/z"))
