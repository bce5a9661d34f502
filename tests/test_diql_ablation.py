"""DIQL's distance ablation (``alpha``): its two ends are DQL's and IQL's targets exactly,
the random-distance control is the method with an untrained predictor, and every mode
trains a stacked seed as it would alone."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from offbench.agents import get_algo, make_config
from offbench.agents.base import Batch
from offbench.errors import InvalidInputError
from offbench.train.loop import train, train_stacked
from tests._agent_fixtures import cartpole_dataset, tiny_batch_source

SMALL = {"hidden": (32, 32), "batch_size": 32, "num_updates": 60, "eval_every": 30,
         "eval_episodes": 2, "log_every": 20, "rnd_updates": 20, "rnd_hidden": (16,)}


def _agent(algo: str, **kw):
    """A small agent whose networks are drawn from ``seed`` (the train loop seeds the same
    way before it builds one): two agents of one seed start from the same nets."""
    torch.manual_seed(kw.get("seed", 0))
    cls = get_algo(algo)
    names = {f.name for f in dataclasses.fields(cls.Config)}
    opts = {"hidden": (8,), "batch_size": 16, "rnd_updates": 5, "rnd_hidden": (8,), **kw}
    return cls(make_config(cls, {k: v for k, v in opts.items() if k in names}), 4, 3)


def _hand_batch() -> Batch:
    """Five transitions, two of them terminal (their target is the reward alone)."""
    g = torch.Generator().manual_seed(7)
    return Batch(obs=torch.randn(5, 4, generator=g), actions=torch.tensor([0, 2, 1, 1, 0]),
                 rewards=torch.tensor([1.0, -0.5, 0.0, 2.0, 0.25]),
                 next_obs=torch.randn(5, 4, generator=g),
                 terminated=torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0]))


def _diql(mode: str, data):
    agent = _agent("diql", alpha=mode, seed=3)
    agent.pretrain(data, torch.Generator().manual_seed(0))
    return agent


def test_alpha_zero_is_dqls_target_and_alpha_one_iqls():
    data, batch = tiny_batch_source(64, 4, 3), _hand_batch()
    zero, one, rnd = _diql("zero", data), _diql("one", data), _diql("rnd", data)
    dql, iql = _agent("dql", seed=5), _agent("iql", seed=5)
    dql.q_target.load_state_dict(zero.q_target.state_dict())
    iql.v.load_state_dict(one.v.state_dict())
    with torch.no_grad():
        y_dql, y_iql = dql.target(batch), iql.target(batch)
        q_max = zero.q_target(batch.next_obs).amax(-1)
    assert torch.equal(zero.target(batch), y_dql)
    assert torch.equal(one.target(batch), y_iql)
    # written out: r + 0.99 (1 - d) max_a Q_hat(s', a); a terminal keeps r alone
    assert torch.allclose(y_dql, batch.rewards + 0.99 * (1 - batch.terminated) * q_max)
    assert y_dql[1] == -0.5 and y_iql[4] == 0.25
    # the method itself lies between the two ends (same nets: all built from seed 3)
    lo, hi = torch.minimum(y_dql, y_iql), torch.maximum(y_dql, y_iql)
    assert torch.equal(rnd.q_target(batch.next_obs), zero.q_target(batch.next_obs))
    y = rnd.target(batch)
    assert bool(((y >= lo - 1e-6) & (y <= hi + 1e-6)).all())
    assert not torch.equal(y, y_dql) and not torch.equal(y, y_iql)


def test_random_control_is_the_method_with_its_predictor_never_trained():
    data = tiny_batch_source(64, 4, 3)
    rnd, random = _diql("rnd", data), _diql("random", data)
    init = _agent("diql", seed=3).rnd.predictor.state_dict()
    trained = rnd.rnd.predictor.state_dict()
    kept = random.rnd.predictor.state_dict()
    assert all(torch.equal(kept[k], init[k]) for k in init)
    assert not all(torch.equal(trained[k], init[k]) for k in init)
    # with rnd_lr = 0 the method's predictor does not move either: then the two are one run
    frozen = _agent("diql", alpha="rnd", seed=3, rnd_lr=0.0)
    gens = [torch.Generator().manual_seed(0) for _ in range(2)]
    frozen.pretrain(data, gens[0])
    random = _agent("diql", alpha="random", seed=3)
    random.pretrain(data, gens[1])
    for _ in range(5):
        a, b = frozen.update(data.sample(16, gens[0])), random.update(data.sample(16, gens[1]))
        assert torch.equal(a["alpha_mean"], b["alpha_mean"]) and 0 < float(a["alpha_mean"]) < 1
    assert all(torch.equal(p, q) for p, q in zip(frozen.q.parameters(), random.q.parameters(),
                                                 strict=True))


def test_constant_modes_log_their_alpha_and_a_typo_is_refused():
    data = tiny_batch_source(64, 4, 3)
    for mode, value in (("zero", 0.0), ("one", 1.0)):
        agent = _diql(mode, data)
        out = agent.update(data.sample(16, torch.Generator().manual_seed(1)))
        assert float(out["alpha_mean"]) == value
    with pytest.raises(InvalidInputError, match="choose one of rnd, zero, one, random"):
        make_config(get_algo("diql"), {"alpha": "half"})


@pytest.fixture(scope="module")
def cartpole():
    return cartpole_dataset(steps=2000)


@pytest.mark.parametrize("mode", ["zero", "one", "random"])
def test_each_mode_trains_a_stacked_seed_as_it_would_alone(mode, cartpole, tmp_path):
    cls = get_algo("diql")
    configs = [make_config(cls, {**SMALL, "alpha": mode, "seed": s}) for s in (4, 1)]
    dirs = [tmp_path / "stacked" / str(s) for s in (4, 1)]
    train_stacked("diql", cartpole, configs, dirs, quiet=True)
    alone = tmp_path / "alone"
    train("diql", cartpole, configs[1], alone, quiet=True)
    for name in ("metrics.jsonl", "evals.jsonl"):
        assert (dirs[1] / name).read_bytes() == (alone / name).read_bytes(), name
