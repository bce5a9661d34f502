"""Minari interop both ways, through Minari's public API."""

from __future__ import annotations

import numpy as np
import pytest

import offbench
from offbench.data.integrity import check_dataset
from offbench.data.minari_io import export_to_minari, load_minari
from offbench.errors import OffbenchError
from tests._data_fixtures import collect_random

FIELDS = (
    "observations",
    "actions",
    "rewards",
    "next_observations",
    "terminations",
    "truncations",
    "episode_starts",
)


def assert_same_transitions(a, b):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_export_then_minari_load_gives_the_same_transitions():
    import minari

    ds = offbench.load_dataset(collect_random("t/cartpole/random-v0", steps=800))
    export_to_minari(ds, "mirror/cartpole/random-v0")
    mds = minari.load_dataset("mirror/cartpole/random-v0")
    assert mds.total_steps == len(ds) and mds.total_episodes == ds.num_episodes
    eps = list(mds.iterate_episodes())
    obs = np.concatenate([e.observations[:-1] for e in eps])
    nxt = np.concatenate([e.observations[1:] for e in eps])
    np.testing.assert_array_equal(obs, ds.observations)
    np.testing.assert_array_equal(nxt, ds.next_observations)
    np.testing.assert_array_equal(np.concatenate([e.actions for e in eps]), ds.actions)
    np.testing.assert_array_equal(np.concatenate([e.terminations for e in eps]), ds.terminations)
    np.testing.assert_array_equal(np.concatenate([e.truncations for e in eps]), ds.truncations)
    # and back through offbench, by its Minari id
    assert_same_transitions(offbench.load_dataset("mirror/cartpole/random-v0"), ds)


def test_dataset_written_by_minari_itself_loads_through_offbench():
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(0)
    buffers, obs_all, act_all, term_all, trunc_all = [], [], [], [], []
    for ep in range(5):
        obs, _ = env.reset(seed=ep)
        observations, actions, rewards, terms, truncs = [obs], [], [], [], []
        for t in range(400):
            a = int(rng.integers(2))
            obs, r, term, trunc, _ = env.step(a)
            trunc = trunc or t == 9 + ep  # cut some episodes short as truncations
            observations.append(obs)
            actions.append(a)
            rewards.append(r)
            terms.append(term)
            truncs.append(trunc)
            if term or trunc:
                break
        buffers.append(
            EpisodeBuffer(
                id=ep,
                observations=np.array(observations),
                actions=np.array(actions),
                rewards=rewards,
                terminations=terms,
                truncations=truncs,
            )
        )
        obs_all.append(np.array(observations))
        act_all += actions
        term_all += terms
        trunc_all += truncs
    minari.create_dataset_from_buffers(
        "foreign/cartpole/handmade-v0",
        buffers,
        env="CartPole-v1",
        algorithm_name="random",
        author="test",
        author_email="t@example.org",
    )
    ds = offbench.load_dataset("foreign/cartpole/handmade-v0")
    check_dataset(ds)
    np.testing.assert_array_equal(ds.observations, np.concatenate([o[:-1] for o in obs_all]))
    np.testing.assert_array_equal(ds.next_observations, np.concatenate([o[1:] for o in obs_all]))
    np.testing.assert_array_equal(ds.actions, act_all)
    np.testing.assert_array_equal(ds.terminations, term_all)
    np.testing.assert_array_equal(ds.truncations, trunc_all)
    assert ds.metadata["env_id"] == "CartPole-v1"


def test_minari_dataset_with_continuous_actions_is_refused():
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    obs_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    act_space = gym.spaces.Box(-1, 1, (1,), np.float32)
    buf = EpisodeBuffer(
        id=0,
        observations=np.zeros((3, 2), np.float32),
        actions=np.zeros((2, 1), np.float32),
        rewards=[0.0, 0.0],
        terminations=[False, True],
        truncations=[False, False],
    )
    minari.create_dataset_from_buffers(
        "foreign/box/cont-v0",
        [buf],
        observation_space=obs_space,
        action_space=act_space,
        algorithm_name="x",
        author="t",
        author_email="t@example.org",
    )
    with pytest.raises(OffbenchError, match="not Discrete"):
        load_minari("foreign/box/cont-v0")


def test_export_refuses_to_overwrite_a_minari_dataset():
    ds = offbench.load_dataset(collect_random(steps=100))
    export_to_minari(ds)
    with pytest.raises(OffbenchError, match="already exists"):
        export_to_minari(ds)


def test_a_failed_export_leaves_nothing_half_made(monkeypatch):
    import minari
    from _mirror_fixtures import install_random_dataset

    from offbench.data.minari_io import local_minari_ids, minari_root

    install_random_dataset("t/cartpole/small-v0", steps=100)
    ds = offbench.load_dataset("t/cartpole/small-v0")
    real = minari.create_dataset_from_buffers

    def dies_halfway(dataset_id, buffer, **kw):
        real(dataset_id, buffer[:1], **kw)  # Minari has written folders and files by now
        raise RuntimeError("killed halfway")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", dies_halfway)
    with pytest.raises(OffbenchError, match="nothing was written"):
        export_to_minari(ds, "mirror/cartpole/small-v0")
    assert not minari_root().exists() or not any(minari_root().iterdir())
    monkeypatch.setattr(minari, "create_dataset_from_buffers", real)
    assert export_to_minari(ds, "mirror/cartpole/small-v0") == "mirror/cartpole/small-v0"
    assert local_minari_ids() == ["mirror/cartpole/small-v0"]
    assert minari.list_local_datasets().keys() == {"mirror/cartpole/small-v0"}
    assert {"mirror", "mirror/cartpole"} <= set(minari.namespace.list_local_namespaces())
    assert len(load_minari("mirror/cartpole/small-v0")) == len(ds)
