"""Loggers besides the JSONL: TensorBoard event files that hold exactly the JSONL's values
(workers and a resumed run included), the plug-in point, and the one-line refusals."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

import offbench
from offbench.runs import read_jsonl, run_path
from offbench.train import loggers
from offbench.train.seeds import Piece, plan_pieces
from tests._agent_fixtures import install_cartpole
from tests._cli import one_line_error, run, run_subprocess

pytest.importorskip("tensorboard")
from tensorboard.backend.event_processing.event_accumulator import (  # noqa: E402
    EventAccumulator,
)

TINY = ["--set", "hidden=32,32", "--set", "batch_size=32", "--set", "log_every=25",
        "--eval-episodes", "2", "--quiet"]


def _read_back(run_dir: Path) -> EventAccumulator:
    """TensorBoard's own reader, told NOT to purge repeated steps: any duplicate stays
    visible, so the test shows the file itself holds each update once."""
    files = [p for p in (run_dir / "tb").iterdir() if "tfevents" in p.name]
    assert len(files) == 1, files
    acc = EventAccumulator(str(run_dir / "tb"), purge_orphaned_data=False)
    acc.Reload()
    return acc


def _assert_equals_jsonl(run_dir: Path) -> None:
    acc = _read_back(run_dir)
    metrics = read_jsonl(run_dir / "metrics.jsonl")
    evals = read_jsonl(run_dir / "evals.jsonl")
    expected = {f"train/{k}": [(r["update"], r[k]) for r in metrics]
                for k in metrics[0] if k != "update"}
    expected.update({f"eval/{k}": [(r["update"], r[k]) for r in evals]
                     for k in ("mean_return", "normalized")})
    assert sorted(acc.Tags()["scalars"]) == sorted(expected)
    for tag, points in expected.items():
        got = [(e.step, np.float32(e.value)) for e in acc.Scalars(tag)]
        assert got == [(u, np.float32(v)) for u, v in points], tag  # float32: simple_value
    config = acc.Tensors("config")[0].tensor_proto.string_val[0]
    assert json.loads(config) == json.loads((run_dir / "config.json").read_text())


def test_tensorboard_scalars_equal_the_jsonl_with_workers_and_a_cut_seed(tmp_path):
    """3 seeds x 200 updates on 2 workers: seed 1 is cut at update 100 between the parent
    and the worker, which continues its event file; every seed's scalars equal its JSONL."""
    did = install_cartpole(steps=1500)
    proc = run_subprocess("eval", "--algo", "dql", "--dataset", did, "--seeds", "0-2",
                          "--steps", "200", "--eval-every", "100", "--workers", "2",
                          "--logger", "tensorboard", "--out", tmp_path, *TINY, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert Piece(1, 100, 200) in plan_pieces({0: 0, 1: 0, 2: 0}, 200, 100, 2)[1]
    for seed in range(3):
        run_dir = run_path(tmp_path, did, "dql", seed)
        assert [r["update"] for r in read_jsonl(run_dir / "evals.jsonl")] == [100, 200]
        _assert_equals_jsonl(run_dir)
        # The logger choice changes no number: nothing of it in the run's protocol.
        assert "tensorboard" not in (run_dir / "config.json").read_text()


def test_resume_rewrites_the_event_file_without_points_after_the_checkpoint(tmp_path):
    """A session stopped at its checkpoint (update 100), then a crash that wrote one more
    log point (125) to both files; --resume drops it from the JSONL and the event file,
    writes 125..200 again, and each update appears once."""
    from offbench.agents import get_algo, make_config
    from offbench.data import load_dataset
    from offbench.train.loop import train_stacked
    from offbench.train.protocol import RunProtocol

    did = install_cartpole(steps=1500)
    protocol = RunProtocol(num_updates=200, eval_every=100, eval_episodes=2, log_every=25)
    config = protocol.apply_to(make_config(get_algo("dql"), {"hidden": "32,32",
                                                             "batch_size": 32}))
    run_dir = run_path(tmp_path, did, "dql", 0)
    train_stacked("dql", load_dataset(did), [config], [run_dir], protocol, quiet=True,
                  stop=100, loggers=(loggers.TensorBoardLogger,))
    crashed = {"update": 125, "loss": 999.0, "q_mean": 999.0, "td_loss": 999.0}
    with open(run_dir / "metrics.jsonl", "a") as f:
        f.write(json.dumps(crashed) + "\n")
    tb = loggers.TensorBoardLogger()
    tb._file = open(next((run_dir / "tb").iterdir()), "ab")  # the crashed session's writer
    tb.write_metrics(125, crashed)
    tb.close()
    proc = run_subprocess("eval", "--algo", "dql", "--dataset", did, "--seeds", "0",
                          "--steps", "200", "--eval-every", "100", "--resume",
                          "--logger", "tensorboard", "--out", tmp_path, *TINY)
    assert proc.returncode == 0, proc.stderr
    steps = [e.step for e in _read_back(run_dir).Scalars("train/loss")]
    assert steps == [25, 50, 75, 100, 125, 150, 175, 200]
    assert 999.0 not in [e.value for e in _read_back(run_dir).Scalars("train/loss")]
    _assert_equals_jsonl(run_dir)


@pytest.mark.usefixtures("without_plugins")  # "Known:" lists installed logger plug-ins too
def test_an_unknown_logger_is_one_line_naming_the_known_ones():
    result = run("eval", "--algo", "dql", "--logger", "tensorbord")
    one_line_error(result, "unknown logger 'tensorbord'. Did you mean 'tensorboard'? "
                           "Known: jsonl, tensorboard")
    result = run("eval", "--algo", "dql", "--logger", "jsonl,wandb")
    one_line_error(result, "unknown logger 'wandb'")
    # Repeatable, comma lists, duplicates: one TensorBoard logger; jsonl is always on.
    assert loggers.resolve_loggers(["tensorboard", "jsonl, tensorboard"]) == \
        (loggers.TensorBoardLogger,)
    assert loggers.resolve_loggers(None) == loggers.resolve_loggers("jsonl") == ()


def test_a_missing_tensorboard_package_is_the_pip_line(monkeypatch):
    for name in [m for m in sys.modules if m == "tensorboard" or m.startswith("tensorboard.")]:
        monkeypatch.setitem(sys.modules, name, None)  # `import tensorboard...` now fails
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    result = run("eval", "--algo", "dql", "--logger", "tensorboard")
    one_line_error(result, "pip install 'offbench[tensorboard]'")


class _Recording:
    """A logger of the test's own: keeps every call, per run folder."""

    calls: dict[str, list] = {}

    def open(self, run_dir, provenance, history):
        self.run_dir = str(run_dir)
        self.calls.setdefault(self.run_dir, []).append(("open", provenance, history))

    def write_metrics(self, update, record):
        self.calls[self.run_dir].append(("metrics", update, dict(record)))

    def write_eval(self, update, record):
        self.calls[self.run_dir].append(("eval", update, dict(record)))

    def close(self):
        self.calls[self.run_dir].append(("close",))


def test_a_registered_logger_receives_every_record(tmp_path, monkeypatch):
    """The plug-in point: a class registered by name gets each seed's every JSONL line,
    in order, between one open (with the run's config.json) and one close."""
    monkeypatch.setattr(loggers, "_REGISTRY", dict(loggers._REGISTRY))
    loggers.register_logger("recording", _Recording)
    _Recording.calls = {}
    did = install_cartpole(steps=1500)
    result = offbench.fit("dql", did, seeds=[0, 1], steps=100, out=tmp_path, eval_every=50,
                          eval_episodes=1, workers=1, quiet=True, logger="recording",
                          hidden=(32, 32), batch_size=32, log_every=25)
    assert sorted(_Recording.calls) == sorted(str(d) for d in result.run_dirs)
    for run_dir in result.run_dirs:
        calls = _Recording.calls[str(run_dir)]
        kind, provenance, history = calls[0]
        assert kind == "open" and history == ([], [])
        assert provenance == json.loads((run_dir / "config.json").read_text())
        assert calls[-1] == ("close",)
        metrics = [(u, r) for k, u, *r in calls[1:-1] if k == "metrics"]
        evals = [(u, r) for k, u, *r in calls[1:-1] if k == "eval"]
        assert [r for _, (r,) in metrics] == read_jsonl(run_dir / "metrics.jsonl")
        assert [r for _, (r,) in evals] == read_jsonl(run_dir / "evals.jsonl")
        assert [u for u, _ in metrics] == [25, 50, 75, 100]
        assert [u for u, _ in evals] == [50, 100]


def test_a_logger_class_needs_the_four_methods():
    with pytest.raises(TypeError, match="missing write_eval"):
        loggers.register_logger("half", type("Half", (), {
            "open": lambda s, *a: None, "write_metrics": lambda s, *a: None,
            "close": lambda s: None}))


def test_a_package_offers_a_logger_through_the_entry_point_group(monkeypatch):
    class _EntryPoint:
        def load(self):
            return _Recording

    monkeypatch.setattr(loggers, "_REGISTRY", dict(loggers._REGISTRY))
    monkeypatch.setattr(loggers, "_plugins", lambda: {"recorder": _EntryPoint()})
    assert "recorder" in loggers.logger_names()
    assert loggers.resolve_loggers("recorder") == (_Recording,)
