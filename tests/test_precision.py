"""`offbench eval --precision`: bf16 trains and is recorded; refusals are one line, exit 2."""

from __future__ import annotations

import json

import pytest

from offbench.runs import read_jsonl, run_path
from offbench.train.precision import cpu_has_bf16
from tests._agent_fixtures import install_cartpole
from tests._cli import one_line_failure, run_subprocess

FAST = ["--set", "hidden=32,32", "--set", "batch_size=64", "--quiet"]
needs_bf16 = pytest.mark.skipif(not cpu_has_bf16(), reason="CPU without AVX512-BF16 or AMX")


@pytest.fixture
def dataset_id():
    return install_cartpole()


def _eval(dataset_id, out, *extra, steps=100, env=None):
    return run_subprocess("eval", "--algo", "dql", "--dataset", dataset_id, "--seeds", "0",
                          "--steps", steps, "--eval-every", 50, "--eval-episodes", 2,
                          "--out", out, *FAST, *extra, env=env)


def _protocol(out, dataset_id):
    config = json.loads((run_path(out, dataset_id, "dql", 0) / "config.json").read_text())
    return config["protocol"]


def _losses(out, dataset_id):
    records = read_jsonl(run_path(out, dataset_id, "dql", 0) / "metrics.jsonl")
    return [r["loss"] for r in records]


@needs_bf16
@pytest.mark.slow
def test_bf16_trains_and_config_records_the_precision(dataset_id, tmp_path):
    fp32, bf16 = tmp_path / "fp32", tmp_path / "bf16"
    for out, extra in ((fp32, []), (bf16, ["--precision", "bf16"])):
        proc = _eval(dataset_id, out, *extra)
        assert proc.returncode == 0, proc.stderr
    assert _protocol(fp32, dataset_id)["precision"] == "fp32"  # the default
    assert _protocol(bf16, dataset_id)["precision"] == "bf16"
    summary = json.loads((run_path(bf16, dataset_id, "dql", 0) / "summary.json").read_text())
    assert summary["num_updates"] == 100 and summary["final_update"] == 100
    # Same seed, same batches: only bfloat16 matrix products can move the losses.
    a, b = _losses(fp32, dataset_id), _losses(bf16, dataset_id)
    assert len(a) == len(b) == 2 and a != b
    assert a == pytest.approx(b, rel=0.2)  # rounding, not a different computation


def test_bf16_on_a_cpu_without_it_is_one_line(dataset_id, tmp_path):
    out = tmp_path / "runs"
    proc = _eval(dataset_id, out, "--precision", "bf16", env={"OFFBENCH_NO_BF16": "1"})
    one_line_failure(proc, "this CPU has no native bfloat16")
    assert "--precision fp32" in " ".join((proc.stdout + proc.stderr).split())
    assert not out.exists()  # refused before any work


def test_unknown_precision_is_one_line(dataset_id, tmp_path):
    out = tmp_path / "runs"
    proc = _eval(dataset_id, out, "--precision", "fp16")
    one_line_failure(proc, "--precision 'fp16': expected one of fp32, bf16")
    assert not out.exists()


@needs_bf16
@pytest.mark.slow
def test_resume_with_another_precision_is_refused(dataset_id, tmp_path):
    out = tmp_path / "runs"
    assert _eval(dataset_id, out).returncode == 0
    summary = run_path(out, dataset_id, "dql", 0) / "summary.json"
    before = summary.read_text()
    proc = _eval(dataset_id, out, "--precision", "bf16", "--resume", steps=200)
    one_line_failure(proc, "the run's precision is 'fp32', this command asks for 'bf16'; resume with --precision fp32")
    assert summary.read_text() == before  # the fp32 run is left as it was
    # The same precision continues the run.
    assert _eval(dataset_id, out, "--resume", steps=200).returncode == 0
    assert json.loads(summary.read_text())["final_update"] == 200
