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


# ---- issue 15: native dtypes and Dict observation spaces -------------------------------


def _minigrid_layout_buffers(lengths=(5, 3), seed=0):
    """Episodes in MiniGrid's Dict layout: image uint8 7x7x3, direction Discrete(4), mission."""
    from minari.data_collector import EpisodeBuffer

    rng = np.random.default_rng(seed)
    buffers = []
    for i, t in enumerate(lengths):
        obs = {"direction": rng.integers(0, 4, t + 1),
               "image": rng.integers(0, 11, (t + 1, 7, 7, 3)).astype(np.uint8),
               "mission": ["use the key to open the door and then get to the goal"] * (t + 1)}
        buffers.append(EpisodeBuffer(
            id=i, observations=obs, actions=rng.integers(0, 7, t),
            rewards=[0.0] * (t - 1) + [0.5], terminations=[False] * (t - 1) + [True],
            truncations=[False] * t))
    return buffers


def _minigrid_space(image_dtype=np.uint8):
    import gymnasium as gym

    high = 255 if image_dtype == np.uint8 else 1.0
    return gym.spaces.Dict({"image": gym.spaces.Box(0, high, (7, 7, 3), image_dtype),
                            "direction": gym.spaces.Discrete(4),
                            "mission": gym.spaces.Text(max_length=64)})


def _write_minari(minari_id, buffers, space):
    import gymnasium as gym
    import minari

    minari.create_dataset_from_buffers(
        minari_id, buffers, observation_space=space, action_space=gym.spaces.Discrete(7),
        algorithm_name="hand", author="t", author_email="t@example.org")


def test_minari_dict_observations_load_with_the_documented_flattening():
    buffers = _minigrid_layout_buffers()
    _write_minari("foreign/minigrid/dict-v0", buffers, _minigrid_space())
    ds = offbench.load_dataset("foreign/minigrid/dict-v0")
    check_dataset(ds)
    # sorted keys: direction (column 0), then the image flattened in C order (columns 1-147);
    # the mission text is dropped; every kept entry fits in uint8, so the result is uint8
    want = np.concatenate([np.concatenate([b.observations["direction"][:, None],
                                           b.observations["image"].reshape(-1, 147)], axis=1)
                           for b in buffers])
    firsts = np.concatenate([np.arange(len(b.actions)) + s for b, s in zip(buffers, (0, 6), strict=True)])
    assert ds.observations.dtype == np.uint8 and ds.obs_shape == (148,)
    np.testing.assert_array_equal(ds.observations, want[firsts])
    np.testing.assert_array_equal(ds.next_observations, want[firsts + 1])
    flat = ds.metadata["observation_flattening"]
    assert [(k["key"], k["offset"], k["size"]) for k in flat["kept"]] == [
        ("direction", 0, 1), ("image", 1, 147)]
    assert flat["dropped"] == ["mission"] and flat["dtype"] == "uint8"
    assert ds.observation_space.high[0] == 3 and ds.observation_space.high[1] == 255


def test_minari_dict_with_a_float_image_flattens_to_float32():
    buffers = _minigrid_layout_buffers(lengths=(4,))
    for b in buffers:
        b.observations["image"] = b.observations["image"].astype(np.float32) / 10
    _write_minari("foreign/minigrid/float-v0", buffers, _minigrid_space(np.float32))
    ds = offbench.load_dataset("foreign/minigrid/float-v0")
    assert ds.observations.dtype == np.float32
    assert ds.metadata["observation_flattening"]["dtype"] == "float32"
    np.testing.assert_array_equal(ds.observations[:, 0], buffers[0].observations["direction"][:-1])
    np.testing.assert_array_equal(ds.observations[:, 1:],
                                  buffers[0].observations["image"][:-1].reshape(4, 147))


def test_minari_dict_with_a_nested_entry_is_refused_in_one_line():
    import gymnasium as gym

    space = gym.spaces.Dict({"pos": gym.spaces.Tuple((gym.spaces.Discrete(3),))})
    from minari.data_collector import EpisodeBuffer

    buf = EpisodeBuffer(id=0, observations={"pos": (np.zeros(3, np.int64),)},
                        actions=np.zeros(2, np.int64), rewards=[0.0, 0.0],
                        terminations=[False, True], truncations=[False, False])
    _write_minari("foreign/nested/tuple-v0", [buf], space)
    with pytest.raises(OffbenchError, match="observation key 'pos' is a Tuple"):
        load_minari("foreign/nested/tuple-v0")


def test_uint8_images_round_trip_bit_exactly_through_the_store_and_minari(monkeypatch):
    import h5py
    import minari

    import offbench.collect
    from offbench.collect import collect
    from offbench.data import store

    monkeypatch.setattr(offbench.collect, "_reference_scores",
                        lambda env_id: {"ref_min_score": 0.0, "ref_max_score": 1.0})
    env_id = "offbench/MiniGrid-DoorKey-5x5-image-v0"
    did = collect(env_id, "random", 400, 0, "t/doorkey/random-v0")
    with h5py.File(store.dataset_dir(did) / store.DATA_FILE) as f:
        on_disk = f["observations"][()]
    ds = offbench.load_dataset(did)
    assert on_disk.dtype == np.uint8 and on_disk.shape == (400, 7, 7, 3)
    np.testing.assert_array_equal(ds.observations, on_disk)
    export_to_minari(ds, "mirror/doorkey/random-v0")
    eps = list(minari.load_dataset("mirror/doorkey/random-v0").iterate_episodes())
    assert all(e.observations.dtype == np.uint8 for e in eps)
    back = offbench.load_dataset("mirror/doorkey/random-v0")
    for name in FIELDS:
        a, b = getattr(back, name), getattr(ds, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert a.tobytes() == b.tobytes(), name
    assert back.observation_space == ds.observation_space
    assert back.metadata["env_id"] == env_id  # evaluation makes the same image-only env
