"""Many seeds at once: a stacked model gives each seed the run it would have alone,
checkpoints stay one per seed (and resume batched or alone), workers change nothing."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from typer.testing import CliRunner

from offbench.agents import get_algo, make_config
from offbench.agents.batched import split_state, stack_states, stacked_agent
from offbench.agents.nets import StackedLinear
from offbench.cli import app
from offbench.errors import OffbenchError
from offbench.runs import load_checkpoint, read_json, read_jsonl, run_path
from offbench.train import TrainRequest, run_seeds, seeds
from offbench.train.loop import train, train_stacked
from offbench.train.seeds import plan_workers
from tests._agent_fixtures import ToyAgent, cartpole_dataset, install_cartpole, tiny_batch_source

SMALL = {"hidden": (32, 32), "batch_size": 32, "num_updates": 60, "eval_every": 30,
         "eval_episodes": 2, "log_every": 20, "rnd_updates": 20, "rnd_hidden": (16,)}


@pytest.fixture(scope="module")
def cartpole():
    return cartpole_dataset(steps=2000)


def _cfg(algo, **kw):
    cls = get_algo(algo)
    names = {f.name for f in dataclasses.fields(cls.Config)}
    return make_config(cls, {k: v for k, v in {**SMALL, **kw}.items() if k in names})


def _assert_same_run(a, b):
    """The same metrics and evaluations, bit for bit: a seed's run is its own."""
    for name in ("metrics.jsonl", "evals.jsonl"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.mark.parametrize("algo", ["dql", "cql", "iql", "diql", "bc", "bcq"])
def test_seed_i_of_a_stacked_run_is_seed_i_trained_alone(algo, cartpole, tmp_path):
    seeds = [3, 0, 5]
    configs = [dataclasses.replace(_cfg(algo), seed=s) for s in seeds]
    dirs = [tmp_path / "stacked" / str(s) for s in seeds]
    summaries = train_stacked(algo, cartpole, configs, dirs, quiet=True)
    assert [s["seed"] for s in summaries] == seeds
    assert all(s["stacked_seeds"] == 3 for s in summaries)
    for k in (0, 2):
        alone = train(algo, cartpole, configs[k], tmp_path / "alone" / str(seeds[k]), quiet=True)
        assert alone["stacked_seeds"] == 1
        _assert_same_run(dirs[k], tmp_path / "alone" / str(seeds[k]))
        assert summaries[k]["final_return"] == alone["final_return"]
    # the seeds really are different runs, not one run copied
    first = [read_jsonl(d / "metrics.jsonl")[1]["loss"] for d in dirs]
    assert len(set(first)) == 3


def test_stacked_checkpoint_is_a_one_seed_checkpoint(cartpole, tmp_path):
    configs = [dataclasses.replace(_cfg("iql"), seed=s) for s in (0, 1)]
    train_stacked("iql", cartpole, configs, [tmp_path / "a", tmp_path / "b"], quiet=True)
    train("iql", cartpole, configs[1], tmp_path / "alone", quiet=True)
    stacked, alone = (load_checkpoint(tmp_path / d / "checkpoint.pt") for d in ("b", "alone"))
    assert stacked["update"] == alone["update"] == 60
    agent = get_algo("iql")(configs[1], 4, 2)
    agent.load_state_dict(stacked["agent"])  # loads into a plain one-seed agent
    ref = get_algo("iql")(configs[1], 4, 2)
    ref.load_state_dict(alone["agent"])
    x = torch.randn(7, 4)
    assert torch.allclose(agent.q_values(x), ref.q_values(x), atol=1e-5)
    assert torch.equal(torch.as_tensor(stacked["generator"]), torch.as_tensor(alone["generator"]))


def test_split_and_stack_are_inverse(cartpole):
    data = tiny_batch_source(64, 4, 3)
    cls = get_algo("diql")
    configs = [make_config(cls, {"seed": s, "hidden": (8,), "batch_size": 16, "rnd_updates": 3,
                                 "rnd_hidden": (8,), "alpha_norm": "dataset"}) for s in (0, 1)]
    stack = stacked_agent(cls, configs, 4, 3)
    agent, template = stack.agent, stack.template
    gens = [torch.Generator().manual_seed(s) for s in (0, 1)]
    agent.pretrain(data, gens)
    agent.update(data.sample(16, gens))
    state = agent.state_dict()
    parts = split_state(state, template, 2)
    assert parts[0]["q"]["0.weight"].shape == (8, 4)  # a one-seed shape
    assert parts[0]["rnd"]["alpha_lo"].shape == ()  # per-seed dataset normalization
    assert parts[0]["rnd"]["alpha_lo"] != parts[1]["rnd"]["alpha_lo"]
    again = stack_states(parts, state)
    assert torch.equal(again["q_opt"]["state"][0]["exp_avg"], state["q_opt"]["state"][0]["exp_avg"])
    assert torch.equal(again["rnd"]["mean"], state["rnd"]["mean"])  # shared stays shared
    for p, q in zip(again["v"].values(), state["v"].values(), strict=True):
        assert torch.equal(p, q)


def test_diql_min_max_is_per_seed():
    from offbench.agents.diql import minmax_normalize

    x = torch.tensor([[1.0, 2.0, 3.0], [10.0, 30.0, 20.0]])
    assert minmax_normalize(x).tolist() == [[0.0, 0.5, 1.0], [0.0, 1.0, 0.5]]


@pytest.mark.parametrize("algo", ["dql", "diql"])
def test_interrupted_stacked_run_resumes_like_an_uninterrupted_one(algo, cartpole, tmp_path,
                                                                   monkeypatch):
    configs = [dataclasses.replace(_cfg(algo), seed=s) for s in (0, 1)]
    full = [tmp_path / "full" / str(s) for s in (0, 1)]
    cut = [tmp_path / "cut" / str(s) for s in (0, 1)]
    train_stacked(algo, cartpole, configs, full, quiet=True)

    cls = get_algo(algo)
    real, calls = cls.update, {"n": 0}

    def dying(self, batch):
        calls["n"] += 1
        if calls["n"] == 45:  # after the checkpoint at 30
            raise KeyboardInterrupt
        return real(self, batch)

    monkeypatch.setattr(cls, "update", dying)
    with pytest.raises(KeyboardInterrupt):
        train_stacked(algo, cartpole, configs, cut, quiet=True)
    monkeypatch.setattr(cls, "update", real)
    resumed = train_stacked(algo, cartpole, configs, cut, resume=True, quiet=True)
    assert [s["resumed_from"] for s in resumed] == [30, 30]
    for a, b in zip(cut, full, strict=True):
        _assert_same_run(a, b)


def test_seeds_at_different_checkpoints_resume_in_groups(tmp_path):
    dataset_id = install_cartpole(steps=1500)
    over = {k: v for k, v in SMALL.items() if not k.startswith("rnd")}
    run_seeds(TrainRequest.build("dql", dataset_id, [0, 1, 2], tmp_path / "ref", over,
                                 quiet=True, workers=1, stack_seeds=True))
    out = tmp_path / "mixed"
    # seed 0 complete, seed 1 stopped at its checkpoint at update 30, seed 2 never started
    run_seeds(TrainRequest.build("dql", dataset_id, [0], out, over, quiet=True, workers=1))
    run_seeds(TrainRequest.build("dql", dataset_id, [1], out, {**over, "num_updates": 30},
                                 quiet=True, workers=1))
    (run_path(out, dataset_id, "dql", 1) / "summary.json").unlink()
    got = run_seeds(TrainRequest.build("dql", dataset_id, [0, 1, 2], out, over, resume=True,
                                       quiet=True, workers=1, stack_seeds=True))
    assert [s["seed"] for s in got] == [0, 1, 2]
    assert got[1]["resumed_from"] == 30 and got[2]["resumed_from"] is None
    for s in (0, 1, 2):
        _assert_same_run(run_path(out, dataset_id, "dql", s),
                         run_path(tmp_path / "ref", dataset_id, "dql", s))


def test_worker_processes_write_the_same_runs(tmp_path):
    dataset_id = install_cartpole(steps=1500)
    over = {k: v for k, v in SMALL.items() if not k.startswith("rnd")}
    one = run_seeds(TrainRequest.build("cql", dataset_id, [0, 1, 2], tmp_path / "one", over,
                                       quiet=True, workers=1, stack_seeds=False))
    two = run_seeds(TrainRequest.build("cql", dataset_id, [0, 1, 2], tmp_path / "two", over,
                                       quiet=True, workers=2, stack_seeds=True))
    assert [s["seed"] for s in two] == [0, 1, 2]
    assert [s["stacked_seeds"] for s in one] == [1, 1, 1]
    assert [s["final_return"] for s in one] == [s["final_return"] for s in two]
    for s in (0, 1, 2):
        _assert_same_run(run_path(tmp_path / "two", dataset_id, "cql", s),
                         run_path(tmp_path / "one", dataset_id, "cql", s))
        assert read_json(run_path(tmp_path / "two", dataset_id, "cql", s) / "summary.json")


def test_plan_workers(monkeypatch):
    monkeypatch.setattr(seeds, "available_cores", lambda: 2)
    assert plan_workers(5, 20_000, can_stack=True) == (2, True)
    assert plan_workers(5, 100, can_stack=True) == (1, True)  # start-up would cost more
    assert plan_workers(1, 10**6, can_stack=True) == (1, True)
    assert plan_workers(5, 20_000, can_stack=False) == (2, False)
    assert plan_workers(3, 100, True, workers=8, stack_seeds=False) == (3, False)
    with pytest.raises(OffbenchError, match="cannot stack seeds"):
        plan_workers(5, 100, can_stack=False, stack_seeds=True)
    with pytest.raises(OffbenchError, match="--workers must be a positive integer"):
        plan_workers(5, 100, True, workers=0)


def test_external_agent_trains_one_seed_at_a_time(cartpole, tmp_path):
    cfgs = [ToyAgent.Config(seed=s, num_updates=20, eval_every=10) for s in (0, 1)]
    with pytest.raises(ValueError, match="cannot stack 2 seeds"):
        train_stacked(ToyAgent, cartpole, cfgs, [tmp_path / "a", tmp_path / "b"], quiet=True)
    # what run_seeds does with it: one plain run per seed
    got = run_seeds(TrainRequest.build(
        "tests._agent_fixtures:ToyAgent", install_cartpole(steps=1500), [0, 1], tmp_path,
        {"num_updates": 20, "eval_every": 10}, quiet=True, workers=1))
    assert [s["stacked_seeds"] for s in got] == [1, 1]


def test_eval_cli_flags(tmp_path):
    dataset_id = install_cartpole(steps=1500)
    runner = CliRunner()
    base = ["eval", "--algo", "bc", "--dataset", dataset_id, "--seeds", "0-1", "--steps", "40",
            "--eval-every", "20", "--eval-episodes", "2", "--set", "hidden=16",
            "--set", "batch_size=32", "--quiet", "--out", str(tmp_path / "r")]
    r = runner.invoke(app, [*base, "--workers", "1", "--stack-seeds", "on"])
    assert r.exit_code == 0, r.output
    assert read_json(run_path(tmp_path / "r", dataset_id, "bc", 1) / "summary.json")[
        "stacked_seeds"] == 2
    r = runner.invoke(app, [*base, "--workers", "0", "--overwrite"])
    assert r.exit_code == 2 and "--workers must be a positive integer" in r.output
    assert "Traceback" not in r.output


def test_only_a_class_that_says_so_itself_is_stacked():
    from offbench.agents.batched import stackable
    from offbench.agents.dql import DQL

    class MyDQL(DQL):  # a user's variant: its update may reduce over dim 1
        pass

    assert stackable(DQL) and not stackable(MyDQL) and not stackable(ToyAgent)
    assert plan_workers(2, 10, can_stack=stackable(MyDQL)) == (1, False)


@pytest.mark.parametrize("rows,fan_in,fan_out", [(256, 256, 256), (7, 100, 147), (512, 64, 128)])
def test_wide_stacked_layer_gives_autograd_bits_in_the_weight_layout(rows, fan_in, fan_out):
    """The wide layer's own backward: the same bits as baddbmm's autograd backward, with
    the weight gradient already contiguous (so accumulating it copies nothing)."""
    torch.manual_seed(0)
    layer = StackedLinear(3, fan_in, fan_out)
    assert layer._direct_grad
    x = torch.randn(3, rows, fan_in, requires_grad=True)
    grad_out = torch.randn(3, rows, fan_out)
    layer(x).backward(grad_out)
    w = layer.weight.detach().clone().requires_grad_(True)
    b = layer.bias.detach().clone().requires_grad_(True)
    x2 = x.detach().clone().requires_grad_(True)
    torch.baddbmm(b.unsqueeze(1), x2, w.transpose(1, 2)).backward(grad_out)
    assert layer.weight.grad.is_contiguous()
    for mine, theirs in ((layer.weight.grad, w.grad), (layer.bias.grad, b.grad), (x.grad, x2.grad)):
        assert torch.equal(mine, theirs)
