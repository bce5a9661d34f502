"""``split = "train"`` in the run protocol: the agent trains on the training episodes of
the dataset's validation split only, the run records it, and runs without the key read
as ``split = "all"`` (every run from before the split existed)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _cli import one_line_error, run

from offbench import fit
from offbench.agents.base import Transitions
from offbench.data import load_dataset
from offbench.data.split import validation_split
from offbench.errors import InvalidInputError
from offbench.ope.driver import RunRef, run_split
from offbench.runs import CONFIG, recorded_protocol, run_difference, run_path
from offbench.train.protocol import RunProtocol, resolve_options

DS = "test/gridworld/indexed-v0"
# one process: the batches are recorded in this one
TINY = {"steps": 30, "eval_every": 30, "eval_episodes": 1, "hidden": (16,),
        "batch_size": 32, "quiet": True, "workers": 1}


def write_indexed_dataset(dataset_id: str = DS) -> str:
    """One-step grid-world episodes whose reward is the transition's own index, so a
    sampled batch names the rows it came from."""
    from offbench.collect.recorder import EpisodeRecorder
    from offbench.data import store
    from offbench.envs import GRIDWORLD_ID, GridWorldEnv

    env = GridWorldEnv()
    nxt, _, terminal = env.transition_table()
    rec, k = EpisodeRecorder(), 0
    for s in env.decision_states():
        for a in range(4):
            rec.reset(env.state_to_obs(s))
            t = nxt[s, a]
            rec.step(a, float(k), env.state_to_obs(t), bool(terminal[t]), not terminal[t])
            k += 1
    store.write_dataset(dataset_id, rec.arrays(), observation_space=env.observation_space,
                        action_space=env.action_space,
                        metadata={"env_id": GRIDWORLD_ID, "ref_min_score": -100.0,
                                  "ref_max_score": env.optimal_return()})
    return dataset_id


@pytest.fixture
def sampled(monkeypatch):
    """Every reward the train loop's batches hold (here: the rows' indices)."""
    seen: list[np.ndarray] = []
    original = Transitions.sample

    def sample(self, batch_size, generator):
        batch = original(self, batch_size, generator)
        seen.append(batch.rewards.detach().cpu().numpy().reshape(-1))
        return batch

    monkeypatch.setattr(Transitions, "sample", sample)
    return seen


def test_split_train_never_samples_a_heldout_transition(tmp_path, sampled):
    write_indexed_dataset()
    dataset = load_dataset(DS)
    split = validation_split(dataset, 0.25, 3)
    assert split.heldout.size > 0
    fit("dql", DS, seeds=[0, 1], out=tmp_path, split="train", split_fraction=0.25,
        split_seed=3, **TINY)
    rows = np.unique(np.concatenate(sampled)).astype(np.int64)
    assert len(sampled) == 30
    assert not np.isin(rows, split.heldout).any()
    assert np.isin(rows, split.train).all() and rows.size > split.train.size // 2
    record = json.loads((run_path(tmp_path, DS, "dql", 0) / CONFIG).read_text())
    assert {k: record["protocol"][k] for k in ("split", "split_fraction", "split_seed")} == {
        "split": "train", "split_fraction": 0.25, "split_seed": 3}


def test_split_all_samples_the_heldout_episodes_too(tmp_path, sampled):
    write_indexed_dataset()
    split = validation_split(load_dataset(DS), 0.25, 3)
    fit("dql", DS, seeds=0, out=tmp_path, **TINY)
    assert np.isin(np.concatenate(sampled).astype(np.int64), split.heldout).any()


def test_old_runs_read_as_split_all_and_ope_says_so(tmp_path):
    write_indexed_dataset()
    dataset = load_dataset(DS)
    fit("dql", DS, seeds=0, out=tmp_path / "old", **TINY)
    fit("dql", DS, seeds=0, out=tmp_path / "new", split="train", split_fraction=0.3, **TINY)
    old = run_path(tmp_path / "old", DS, "dql", 0)
    record = json.loads((old / CONFIG).read_text())
    for key in ("split", "split_fraction", "split_seed"):  # as a run from before the split
        del record["protocol"][key]
    (old / CONFIG).write_text(json.dumps(record))
    assert recorded_protocol(old)["split"] == "all"
    _, held = run_split(RunRef("x/dql/seed0", old, "dql", 0), dataset)
    assert held["trained_on_heldout"] is True and held["fraction"] == 0.1
    new = run_path(tmp_path / "new", DS, "dql", 0)
    split, held = run_split(RunRef("x/dql/seed0", new, "dql", 0), dataset)
    assert held == {"fraction": 0.3, "seed": 0, "trained_on_heldout": False,
                    "heldout_episodes": int(split.heldout_episodes.size)}
    assert np.array_equal(split.heldout, validation_split(dataset, 0.3, 0).heldout)
    # resuming the old run as split = train is another run, named
    protocol, config = resolve_options("dql", {"split": "train", "num_updates": 30,
                                               "eval_every": 30, "eval_episodes": 1,
                                               "hidden": "16", "batch_size": 32})
    assert run_difference(old, "dql", config, protocol, dataset)[:2] == ("split", "all")


def test_split_settings_are_checked():
    assert RunProtocol().split == "all"
    with pytest.raises(InvalidInputError, match="choose one of all, train"):
        RunProtocol.from_overrides({"split": "heldout"})
    with pytest.raises(InvalidInputError, match="apply only with split = train"):
        RunProtocol.from_overrides({"split_fraction": "0.2"})
    with pytest.raises(InvalidInputError, match="split_fraction must be"):
        RunProtocol.from_overrides({"split": "train", "split_fraction": 1.0})
    proto, _ = RunProtocol.from_overrides({"split": "train", "split_fraction": "0.2"})
    assert proto.split_fraction == 0.2


def test_eval_split_flag(tmp_path):
    write_indexed_dataset()
    res = run("eval", "--algo", "bc", "--dataset", DS, "--seeds", "0", "--steps", "10",
              "--eval-every", "10", "--eval-episodes", "1", "--set", "hidden=8", "--split",
              "train", "--out", str(tmp_path), "--quiet")
    assert res.exit_code == 0, res.output
    record = json.loads((run_path(tmp_path, DS, "bc", 0) / CONFIG).read_text())
    assert record["protocol"]["split"] == "train"
    one_line_error(run("eval", "--algo", "bc", "--dataset", DS, "--split", "half", "--out",
                       str(tmp_path / "b")), "choose one of all, train")


def test_a_sweep_protocol_names_the_split_in_its_settings(tmp_path):
    from offbench.sweep.protocol import cells_of, load_protocol

    path = tmp_path / "protocol.toml"
    text = ('algos = ["dql"]\ndatasets = ["offbench/cartpole/random-v0"]\nseeds = "0-1"\n'
            '[settings]\nnum_updates = 100\nsplit = "train"\nsplit_fraction = {f}\n')
    path.write_text(text.format(f="0.2"))
    (cell,) = cells_of(load_protocol(path))
    protocol, _ = resolve_options("dql", cell.settings)
    assert (protocol.split, protocol.split_fraction, protocol.split_seed) == ("train", 0.2, 0)
    path.write_text(text.format(f="1.5"))
    with pytest.raises(InvalidInputError, match="split_fraction must be a number in") as err:
        load_protocol(path)
    assert str(path) in str(err.value)
