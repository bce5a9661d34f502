"""The shared train loop: run files, scores, resume, bad input, and learning on CartPole."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest

from offbench.agents import get_algo, make_config
from offbench.envs.evaluate import eval_seed
from offbench.errors import OffbenchError
from offbench.runs import load_agent, load_checkpoint, read_jsonl, run_path, save_checkpoint
from offbench.train import parse_seeds, train
from tests._agent_fixtures import cartpole_dataset, heuristic_action

SMALL = {"hidden": (32, 32), "batch_size": 64, "num_updates": 200, "eval_every": 100,
         "eval_episodes": 3, "log_every": 50}


@pytest.fixture(scope="module")
def cartpole():
    return cartpole_dataset(steps=3000)


def _cfg(algo="dql", **kw):
    return make_config(get_algo(algo), {**SMALL, **kw})


def test_run_directory_holds_every_record(cartpole, tmp_path):
    run = tmp_path / "run"
    summary = train("dql", cartpole, _cfg(), run, quiet=True)
    assert sorted(p.name for p in run.iterdir() if p.name != ".lock") == [
        "checkpoint.pt", "config.json", "evals.jsonl", "metrics.jsonl", "summary.json"]
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == "dql" and config["protocol"]["num_updates"] == 200
    assert config["dataset"]["id"] == cartpole.id and config["dataset"]["env_id"] == "CartPole-v1"
    assert "offbench_version" in config and "git_commit" in config
    assert config["algo_origin"] is None  # offbench's own agent: its version says it all
    assert config["protocol"]["eval_seed"] == eval_seed(0)

    metrics = read_jsonl(run / "metrics.jsonl")
    assert [m["update"] for m in metrics] == [50, 100, 150, 200]
    assert all(np.isfinite(m["td_loss"]) for m in metrics)
    evals = read_jsonl(run / "evals.jsonl")
    assert [e["update"] for e in evals] == [100, 200]
    for e in evals:
        assert len(e["returns"]) == 3
        assert e["mean_return"] == pytest.approx(np.mean(e["returns"]))
        assert e["normalized"] == pytest.approx(100 * (e["mean_return"] - 22.0) / (500 - 22))
    on_disk = json.loads((run / "summary.json").read_text())
    assert on_disk == summary
    assert summary["status"] == "complete" and summary["final_update"] == 200
    assert summary["final_return"] == evals[-1]["mean_return"]
    assert summary["best_return"] == max(e["mean_return"] for e in evals)
    assert summary["updates_per_s"] > 0 and summary["score_note"] is None


def test_evaluation_returns_match_a_hand_rolled_episode(cartpole, tmp_path):
    """The vectorized evaluation scores sub-env i exactly as a plain seeded episode."""
    from offbench.envs.evaluate import evaluate, make_eval_env

    class Heuristic:
        def act(self, obs):
            return np.array([heuristic_action(o) for o in obs])

    envs = make_eval_env("CartPole-v1", 3)
    got = evaluate(Heuristic(), envs, seed=100)
    envs.close()
    env = gym.make("CartPole-v1")
    want = []
    for i in range(3):
        obs, _ = env.reset(seed=100 + i)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(heuristic_action(obs))
            total, done = total + r, term or trunc
        want.append(total)
    assert got == want


def test_evaluation_uses_the_env_kwargs_recorded_in_env_spec(cartpole, tmp_path):
    spec = json.dumps({"id": "CartPole-v1", "kwargs": {"sutton_barto_reward": True}})
    ds = dataclasses.replace(cartpole, metadata={**cartpole.metadata, "env_spec": spec})
    summary = train("bc", ds, _cfg("bc", num_updates=50, eval_every=50), tmp_path / "r",
                    quiet=True)
    returns = read_jsonl(tmp_path / "r" / "evals.jsonl")[-1]["returns"]
    assert set(returns) <= {-1.0, 0.0}  # Sutton & Barto reward: 0 per step, -1 on failure
    assert summary["final_return"] <= 0
    config = json.loads((tmp_path / "r" / "config.json").read_text())
    assert config["dataset"]["env_kwargs"] == {"sutton_barto_reward": True}


def test_no_reference_scores_gives_raw_returns_and_says_so(tmp_path):
    ds = cartpole_dataset(steps=1000, refs=False)
    summary = train("bc", ds, _cfg("bc", num_updates=100), tmp_path / "r", quiet=True)
    assert summary["final_normalized"] is None and summary["best_normalized"] is None
    assert summary["score_note"] == "no reference scores: raw returns"
    assert all(e["normalized"] is None for e in read_jsonl(tmp_path / "r" / "evals.jsonl"))


@pytest.mark.parametrize("algo", ["dql", "diql"])
def test_resume_after_interruption_ends_like_an_uninterrupted_run(algo, cartpole, tmp_path,
                                                                  monkeypatch):
    cfg = _cfg(algo, num_updates=300, rnd_updates=20) if algo == "diql" else _cfg(algo,
                                                                                num_updates=300)
    full = train(algo, cartpole, cfg, tmp_path / "full", quiet=True)

    cls = get_algo(algo)
    real_update, calls = cls.update, {"n": 0}

    def dying_update(self, batch):
        calls["n"] += 1
        if calls["n"] == 170:  # after the checkpoint at 100, before the one at 200
            raise KeyboardInterrupt
        return real_update(self, batch)

    monkeypatch.setattr(cls, "update", dying_update)
    with pytest.raises(KeyboardInterrupt):
        train(algo, cartpole, cfg, tmp_path / "cut", quiet=True)
    monkeypatch.setattr(cls, "update", real_update)
    assert not (tmp_path / "cut" / "summary.json").exists()
    assert [e["update"] for e in read_jsonl(tmp_path / "cut" / "evals.jsonl")] == [100]

    resumed = train(algo, cartpole, cfg, tmp_path / "cut", resume=True, quiet=True)
    assert resumed["resumed_from"] == 100
    assert read_jsonl(tmp_path / "cut" / "evals.jsonl") == read_jsonl(tmp_path / "full" /
                                                                       "evals.jsonl")
    cut_metrics = [m for m in read_jsonl(tmp_path / "cut" / "metrics.jsonl")]
    assert cut_metrics == read_jsonl(tmp_path / "full" / "metrics.jsonl")
    assert resumed["final_return"] == full["final_return"]


def test_resume_of_a_complete_run_returns_it_and_can_extend_it(cartpole, tmp_path):
    first = train("dql", cartpole, _cfg(), tmp_path / "r", quiet=True)
    assert train("dql", cartpole, _cfg(), tmp_path / "r", resume=True, quiet=True) == first
    longer = train("dql", cartpole, _cfg(num_updates=300), tmp_path / "r", resume=True,
                   quiet=True)
    assert longer["final_update"] == 300 and longer["resumed_from"] == 200
    straight = train("dql", cartpole, _cfg(num_updates=300), tmp_path / "s", quiet=True)
    assert longer["final_return"] == straight["final_return"]
    with pytest.raises(OffbenchError, match="already at update 300, beyond --steps 200"):
        train("dql", cartpole, _cfg(), tmp_path / "r", resume=True)


def test_checkpoint_from_another_algorithm_is_refused(cartpole, tmp_path):
    train("dql", cartpole, _cfg(num_updates=100), tmp_path / "r", quiet=True)
    (tmp_path / "r" / "summary.json").unlink()
    with pytest.raises(OffbenchError, match="the run's algo is 'dql', this command asks for 'cql'; resume with --algo dql"):
        train("cql", cartpole, _cfg("cql", num_updates=100), tmp_path / "r", resume=True)


def test_resume_with_changed_options_is_refused(cartpole, tmp_path):
    train("dql", cartpole, _cfg(num_updates=100), tmp_path / "r", quiet=True)
    with pytest.raises(OffbenchError, match="the run's lr is 0.0003, this command asks for 0.001; resume with --set lr=0.0003"):
        train("dql", cartpole, _cfg(num_updates=200, lr=1e-3), tmp_path / "r", resume=True)


def _forget(run, field):
    """The run as written before ``field`` existed: neither record holds it."""
    record = json.loads((run / "config.json").read_text())
    del record["config"][field]
    (run / "config.json").write_text(json.dumps(record))
    ckpt = load_checkpoint(run / "checkpoint.pt")
    del ckpt["config"][field]
    save_checkpoint(run / "checkpoint.pt", ckpt)


def test_an_iql_run_recorded_without_policy_is_the_greedy_run_it_trained(cartpole, tmp_path):
    run = tmp_path / "r"
    train("iql", cartpole, _cfg("iql", num_updates=100, policy="greedy"), run, quiet=True)
    _forget(run, "policy")
    agent = load_agent(run, dims=(4, 2))  # IQL's default is AWR now: this one has no pi
    assert agent.config.policy == "greedy" and not hasattr(agent, "pi")
    (run / "summary.json").unlink()
    with pytest.raises(OffbenchError, match="the run's policy is 'greedy', this command asks "
                                            "for 'awr'; resume with --set policy=greedy"):
        train("iql", cartpole, _cfg("iql", num_updates=200), run, resume=True)
    resumed = train("iql", cartpole, _cfg("iql", num_updates=200, policy="greedy"), run,
                    resume=True, quiet=True)
    assert resumed["resumed_from"] == 100


def test_existing_run_is_not_silently_overwritten(cartpole, tmp_path):
    train("bc", cartpole, _cfg("bc", num_updates=100), tmp_path / "r", quiet=True)
    with pytest.raises(OffbenchError, match="already holds a run; pass --resume"):
        train("bc", cartpole, _cfg("bc", num_updates=100), tmp_path / "r")
    again = train("bc", cartpole, _cfg("bc", num_updates=100), tmp_path / "r", overwrite=True,
                  quiet=True)
    assert again["status"] == "complete"


def test_non_discrete_action_space_is_refused(cartpole, tmp_path):
    box = dataclasses.replace(cartpole, action_space=gym.spaces.Box(-1, 1, (1,)))
    with pytest.raises(OffbenchError, match="not Discrete"):
        train("dql", box, _cfg(), tmp_path / "r")
    assert not (tmp_path / "r").exists()


def test_nan_rewards_are_refused(cartpole, tmp_path):
    rewards = cartpole.rewards.copy()
    rewards[5] = np.nan
    with pytest.raises(OffbenchError, match="rewards contain NaN or inf"):
        train("dql", dataclasses.replace(cartpole, rewards=rewards), _cfg(), tmp_path / "r")


def test_divergence_is_one_clear_error(cartpole, tmp_path):
    with pytest.raises(OffbenchError, match="diverged at update"):
        train("dql", cartpole, _cfg(lr=1e6, gamma=1.0), tmp_path / "r", quiet=True)


def test_unwritable_run_dir_is_refused(cartpole, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(OffbenchError, match="cannot write runs to"):
        train("dql", cartpole, _cfg(), blocker / "run")


def test_parse_seeds():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3") == [3]
    assert parse_seeds("1-3,7,2") == [1, 2, 3, 7]
    for bad in ("a-b", "4-1", "", "-1", "1,,2"):
        with pytest.raises(OffbenchError, match="--seeds"):
            parse_seeds(bad)


def test_run_path_layout(tmp_path):
    assert run_path(tmp_path, "offbench/cartpole/dqlrnd-v0", "diql", 3) == (
        tmp_path / "offbench__cartpole__dqlrnd-v0" / "diql" / "seed3")
    assert run_path(tmp_path, "a/b-v0", "pkg.mod:Agent", 0).parent.name == "pkg.mod.Agent"


LEARN = {"num_updates": 2000, "eval_every": 1000, "eval_episodes": 10}


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dql", "cql", "iql", "diql", "bc", "bcq"])
def test_each_algorithm_learns_cartpole_well_above_random(algo, tmp_path):
    """Random CartPole scores about 22; the fixture's behaviour data averages about 150."""
    ds = cartpole_dataset(steps=8000)
    summary = train(algo, ds, make_config(get_algo(algo), LEARN), tmp_path / algo, quiet=True)
    assert summary["final_return"] > 100, summary
