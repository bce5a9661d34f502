"""The flat HDF5 store: Q-learning view, integrity, immutability, verification, atomicity."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import offbench
from offbench.data import store
from offbench.data.integrity import check_arrays, check_dataset
from offbench.errors import OffbenchError
from tests._data_fixtures import (
    ACT_SPACE,
    OBS_SPACE,
    collect_random,
    hand_built_arrays,
    write_hand_built,
)


def test_qlearning_view_on_hand_built_episodes():
    ds = offbench.load_dataset(write_hand_built())
    check_dataset(ds)
    assert len(ds) == 6 and ds.num_episodes == 3
    np.testing.assert_array_equal(ds.episode_starts, [0, 3, 5])
    np.testing.assert_array_equal(ds.episode_lengths, [3, 2, 1])
    # the last transition of every episode is kept, with its exact next observation
    np.testing.assert_array_equal(
        ds.next_observations,
        [[1, 0], [2, 0], [3, 0], [0, 2], [0, 3], [-9, -9]],
    )
    # done is termination only: the truncated episode bootstraps
    np.testing.assert_array_equal(ds.terminations, [0, 0, 1, 0, 0, 1])
    np.testing.assert_array_equal(ds.truncations, [0, 0, 0, 0, 1, 0])
    assert ds.actions.dtype == np.int64
    np.testing.assert_allclose(ds.episode_returns, [7.0, -2.0, 7.0])


def test_recorder_marks_budget_cut_episode_as_truncated():
    from offbench.collect.recorder import EpisodeRecorder

    rec = EpisodeRecorder()
    rec.reset([0.0, 0.0])
    rec.step(0, 1.0, [1.0, 1.0], False, False)
    a = rec.arrays()
    assert a["truncations"].tolist() == [True] and a["terminations"].tolist() == [False]
    np.testing.assert_array_equal(a["final_observations"], [[1.0, 1.0]])


def test_collected_dataset_passes_integrity_and_spaces():
    ds = offbench.load_dataset(collect_random(steps=700))
    check_dataset(ds)
    assert len(ds) == 700
    assert ds.episode_lengths.sum() == 700
    assert all(ds.observation_space.contains(o) for o in ds.observations[:50])
    assert set(np.unique(ds.actions)) <= {0, 1}
    assert ds.metadata["env_id"] == "CartPole-v1"
    assert ds.metadata["recipe"]["command"].startswith("offbench collect --env CartPole-v1")


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda a: a["rewards"].__setitem__(1, np.nan), "NaN"),
        (lambda a: a["actions"].__setitem__(0, 3), "outside the action space"),
        (lambda a: a["terminations"].__setitem__(0, True), "inside an episode"),
        (
            lambda a: (
                a["truncations"].__setitem__(2, False) or a["terminations"].__setitem__(2, False)
            ),
            "ends without",
        ),
        (lambda a: a.__setitem__("episode_starts", np.array([0, 4, 3])), "strictly increasing"),
    ],
)
def test_integrity_checker_rejects(mutate, message):
    arrays = hand_built_arrays()
    mutate(arrays)
    with pytest.raises(OffbenchError, match=message):
        check_arrays(arrays, OBS_SPACE, ACT_SPACE)


def test_non_discrete_action_space_is_refused():
    import gymnasium as gym

    with pytest.raises(OffbenchError, match="not Discrete"):
        store.write_dataset(
            "t/box-v0",
            hand_built_arrays(),
            observation_space=OBS_SPACE,
            action_space=gym.spaces.Box(-1, 1, (1,)),
        )


def test_same_content_is_idempotent_and_different_content_names_next_version():
    did = write_hand_built("t/imm-v0")
    sha = store.read_manifest(store.dataset_dir(did))["files"]["data.h5"]["sha256"]
    write_hand_built("t/imm-v0")  # identical: accepted, unchanged
    assert store.read_manifest(store.dataset_dir(did))["files"]["data.h5"]["sha256"] == sha
    write_hand_built("t/imm-v1")
    arrays = hand_built_arrays()
    arrays["rewards"][0] = 2.0
    with pytest.raises(OffbenchError, match=r"t/imm-v2"):
        store.write_dataset("t/imm-v0", arrays, observation_space=OBS_SPACE, action_space=ACT_SPACE)
    assert store.read_manifest(store.dataset_dir(did))["files"]["data.h5"]["sha256"] == sha


def test_same_seed_gives_byte_identical_files():
    a = collect_random("t/a-v0", steps=300, seed=3)
    b = collect_random("t/b-v0", steps=300, seed=3)
    ma = store.read_manifest(store.dataset_dir(a))
    mb = store.read_manifest(store.dataset_dir(b))
    assert ma["content_sha256"] == mb["content_sha256"]
    c = collect_random("t/c-v0", steps=300, seed=4)
    assert store.read_manifest(store.dataset_dir(c))["content_sha256"] != ma["content_sha256"]


def test_verify_catches_one_flipped_byte():
    did = write_hand_built()
    assert store.verify(did) == []
    path = store.dataset_dir(did) / "data.h5"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    assert store.verify(did) == ["data.h5 sha256 mismatch"]
    with pytest.raises(OffbenchError, match="damaged"):
        offbench.load_dataset(did)


def test_truncated_file_is_a_clear_error():
    from offbench.data.hdf5 import read_h5

    did = write_hand_built()
    path = store.dataset_dir(did) / "data.h5"
    path.write_bytes(path.read_bytes()[:500])
    with pytest.raises(OffbenchError, match="damaged or truncated"):
        read_h5(path)
    with pytest.raises(OffbenchError, match="damaged"):
        offbench.load_dataset(did)


def test_exception_mid_write_leaves_nothing_visible(monkeypatch):
    from offbench.data import hdf5

    def boom(path, arrays, metadata, **options):
        path.write_bytes(b"partial")
        raise RuntimeError("disk full")

    monkeypatch.setattr(store, "write_h5", boom)
    with pytest.raises(RuntimeError):
        write_hand_built("t/boom-v0")
    assert not store.is_installed("t/boom-v0")
    assert not store.dataset_dir("t/boom-v0").exists()
    assert [p.name for p in store.datasets_root().iterdir() if p.name != ".lock"] == []
    assert hdf5.write_h5 is not boom


def test_kill_9_during_collect_leaves_no_dataset(tmp_path):
    env = {**os.environ}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "offbench.cli",
            "collect",
            "--env",
            "CartPole-v1",
            "--steps",
            "5000000",
            "--id",
            "t/killed-v0",
            "--quiet",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(3.0)
    assert proc.poll() is None, "collect finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not store.is_installed("t/killed-v0")
    assert "t/killed-v0" not in store.installed_ids()
    with pytest.raises(OffbenchError, match="unknown dataset"):
        offbench.load_dataset("t/killed-v0")


def test_folder_without_manifest_is_damaged_and_never_replaced():
    d = store.dataset_dir("t/half-v0")
    d.mkdir(parents=True)
    (d / "data.h5").write_bytes(b"junk")
    assert not store.is_installed("t/half-v0")
    assert "t/half-v0" not in store.installed_ids()
    assert [(e.id, e.manifest) for e in store.scan()] == [("t/half-v0", None)]
    with pytest.raises(OffbenchError, match="holds no valid dataset.*delete --force"):
        write_hand_built("t/half-v0")
    assert (d / "data.h5").read_bytes() == b"junk"
    with pytest.raises(OffbenchError, match="--force"):
        store.delete("t/half-v0")
    store.delete("t/half-v0", force=True)
    write_hand_built("t/half-v0")
    assert store.verify("t/half-v0") == []


def test_unknown_id_suggests_the_closest():
    write_hand_built("t/cartpole-v0")
    with pytest.raises(OffbenchError, match="Did you mean 't/cartpole-v0'"):
        offbench.load_dataset("t/cartpol-v0")
    with pytest.raises(OffbenchError, match="not a dataset id"):
        offbench.load_dataset("no version here")


def test_delete_removes_dataset():
    did = write_hand_built()
    store.delete(did)
    assert not store.is_installed(did)
    with pytest.raises(OffbenchError, match="not installed"):
        store.delete(did)


def test_manifest_carries_minari_metadata_and_provenance():
    did = collect_random(steps=200)
    m = store.read_manifest(store.dataset_dir(did))
    meta = m["metadata"]
    for key in (
        "dataset_id",
        "env_id",
        "env_spec",
        "observation_space",
        "action_space",
        "algorithm_name",
        "code_permalink",
        "total_steps",
        "total_episodes",
        "recipe",
        "seed",
        "versions",
    ):
        assert key in meta, key
    assert json.loads(meta["env_spec"])["id"] == "CartPole-v1"
    assert m["files"]["data.h5"]["size"] == (store.dataset_dir(did) / "data.h5").stat().st_size


def test_episode_summary_keeps_the_budget_cut_episode_out_of_the_returns():
    from tests._data_fixtures import write_budget_cut

    ds = offbench.load_dataset(write_budget_cut())
    # the recorder flags the cut episode as truncated: only the time limit tells them apart
    np.testing.assert_array_equal(ds.truncations[ds.episode_ends - 1], [False, True, True])
    assert ds.time_limit == 3
    np.testing.assert_array_equal(ds.episode_complete, [True, True, False])
    assert ds.episode_summary() == {
        "complete_episodes": 2, "mean_return": 2.5, "min_return": 2.0, "max_return": 3.0,
        "cut_episodes": [{"episode": 2, "length": 2, "return": 20.0}],
        "fragment_episodes": 0, "time_limit": 3,
    }


def test_episode_summary_without_a_time_limit_counts_every_truncation_complete():
    ds = offbench.load_dataset(write_hand_built())  # terminated, truncated, terminated
    assert ds.time_limit is None
    s = ds.episode_summary()
    assert s["complete_episodes"] == 3 and s["cut_episodes"] == [] and s["max_return"] == 7.0
    assert s["mean_return"] == pytest.approx(12.0 / 3)


def test_one_step_samples_are_fragments_not_a_cut_episode():
    from offbench.collect import collect
    from offbench.envs import GRIDWORLD_ID

    ds = offbench.load_dataset(collect(GRIDWORLD_ID, "gridworld-uniform", 300, 0, "t/grid-v0"))
    s = ds.episode_summary()
    ended = ds.terminations[ds.episode_ends - 1]
    assert ds.num_episodes == 300 and s["time_limit"] == 100
    # a one-step sample is complete only if it enters the goal; the rest are fragments
    assert s["complete_episodes"] == int(ended.sum()) and s["cut_episodes"] == []
    assert s["fragment_episodes"] == 300 - int(ended.sum()) > 0


# ---- native observation dtypes (issue 15) -------------------------------------------


def _image_arrays(dtype=np.uint8):
    """Two episodes of 7x7x3 images holding MiniGrid-like codes (0..10)."""
    from offbench.collect.recorder import EpisodeRecorder

    rng = np.random.default_rng(1)
    frames = rng.integers(0, 11, (7, 7, 7, 3)).astype(dtype)
    rec = EpisodeRecorder()
    rec.reset(frames[0])
    rec.step(0, 0.0, frames[1], False, False)
    rec.step(1, 0.9, frames[2], True, False)
    rec.reset(frames[3])
    for i in (4, 5, 6):
        rec.step(2, 0.0, frames[i], False, i == 6)
    return rec.arrays(), frames


def test_recorder_keeps_integer_images_and_stores_floats_as_float32():
    arrays, frames = _image_arrays()
    assert arrays["observations"].dtype == np.uint8
    assert arrays["observations"].shape == (5, 7, 7, 3)
    np.testing.assert_array_equal(arrays["observations"], frames[[0, 1, 3, 4, 5]])
    np.testing.assert_array_equal(arrays["final_observations"], frames[[2, 6]])
    as_float64, _ = _image_arrays(np.float64)
    assert as_float64["observations"].dtype == np.float32  # as every dataset so far


def test_uint8_images_stay_uint8_in_the_file_and_in_memory():
    import gymnasium as gym
    import h5py

    arrays, frames = _image_arrays()
    space = gym.spaces.Box(0, 255, (7, 7, 3), np.uint8)
    folder = store.write_dataset("t/images/uint8-v0", arrays, observation_space=space,
                                 action_space=gym.spaces.Discrete(7))
    with h5py.File(folder / store.DATA_FILE) as f:
        assert f["observations"].dtype == np.uint8 and f["observations"].shape == (5, 7, 7, 3)
        assert f["final_observations"].dtype == np.uint8
    ds = offbench.load_dataset("t/images/uint8-v0")
    check_dataset(ds)
    assert ds.observations.dtype == ds.next_observations.dtype == np.uint8
    assert ds.obs_shape == (7, 7, 3) and ds.observation_space == space
    # exact next observations, the final one of each episode from the stored finals
    np.testing.assert_array_equal(ds.next_observations, frames[[1, 2, 4, 5, 6]])
