"""The GPU path: one process trains every seed stacked on the device.

The planning rule is checked everywhere; training on CUDA only where a GPU is visible
(CI has none: those tests skip). Results on a GPU are not promised bit-identical to the
CPU's or between stack sizes (cuBLAS picks kernels by shape), so the GPU tests compare
within a tolerance.
"""

from __future__ import annotations

import math

import pytest
import torch
from typer.testing import CliRunner

from offbench.cli import app
from offbench.errors import OffbenchError
from offbench.runs import CHECKPOINT, load_checkpoint, run_path
from offbench.train.request import TrainRequest
from offbench.train.seeds import plan_workers, run_seeds
from tests.test_batched import SMALL, install_cartpole

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")


def test_a_gpu_plan_is_one_process_with_every_seed_stacked(monkeypatch):
    monkeypatch.setattr("offbench.train.seeds.available_cores", lambda: 16)
    assert plan_workers(100, 10**6, can_stack=True, device="cuda") == (1, True)
    assert plan_workers(5, 10**6, can_stack=True, device="cuda:1") == (1, True)
    assert plan_workers(5, 10**6, can_stack=True, device="cpu") == (5, True)
    with pytest.raises(OffbenchError, match="one process trains every seed on a GPU"):
        plan_workers(5, 10**6, True, workers=2, device="cuda")


@needs_cuda
def test_stacked_seeds_train_on_cuda_like_single_ones(tmp_path):
    dataset_id = install_cartpole(steps=1500)
    over = {**{k: v for k, v in SMALL.items() if not k.startswith("rnd")}, "device": "cuda"}
    stacked = run_seeds(TrainRequest.build("dql", dataset_id, [0, 1, 2], tmp_path / "s", over,
                                           quiet=True))
    assert [s["stacked_seeds"] for s in stacked] == [3, 3, 3]
    single = run_seeds(TrainRequest.build("dql", dataset_id, [1], tmp_path / "one", over,
                                          quiet=True, stack_seeds=False))
    assert all(math.isfinite(s["final_return"]) for s in stacked)
    a = load_checkpoint(run_path(tmp_path / "s", dataset_id, "dql", 1) / CHECKPOINT)
    b = load_checkpoint(run_path(tmp_path / "one", dataset_id, "dql", 1) / CHECKPOINT)
    for key, w in a["agent"]["q"].items():  # the same seed's weights, up to cuBLAS's order
        torch.testing.assert_close(w, b["agent"]["q"][key], rtol=1e-3, atol=1e-4)
    assert single[0]["seed"] == 1


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is here: --device cuda is valid")
def test_device_flag_without_a_gpu_is_one_line_and_exit_2(tmp_path):
    result = CliRunner().invoke(app, ["eval", "--algo", "dql", "--device", "cuda",
                                      "--steps", "10", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "device=cuda" in result.output and "Traceback" not in result.output
    assert not any(tmp_path.iterdir())
