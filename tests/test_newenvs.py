"""Issue 15's environments: LunarLander-v3 (the box2d extra) and MiniGrid's symbolic image
(the minigrid extra): collections pass the integrity checker, uint8 images stay uint8 from
the env to the file to the agent, and a missing extra is one line naming its pip."""

from __future__ import annotations

import sys

import h5py
import numpy as np
import pytest

import offbench
import offbench.collect
from offbench.collect import collect
from offbench.data import store
from offbench.data.integrity import check_dataset
from offbench.envs import MINIGRID_VARIANTS, MissingExtraError, make_env
from offbench.envs.extras import extra_for
from tests._cli import one_line_error, run

DOORKEY, FOURROOMS = "offbench/MiniGrid-DoorKey-5x5-image-v0", "offbench/MiniGrid-FourRooms-image-v0"
NEW_ENVS = ["LunarLander-v3", DOORKEY, FOURROOMS]
FAST = ["--set", "hidden=32,32", "--set", "batch_size=32", "--quiet"]


@pytest.fixture(autouse=True)
def _quick_refs(monkeypatch):
    """Reference scores take 100 random episodes (25k steps on DoorKey): fixed numbers here;
    test_collectors covers the real ones."""
    monkeypatch.setattr(offbench.collect, "_reference_scores",
                        lambda env_id: {"ref_min_score": 0.0, "ref_max_score": 1.0})


@pytest.mark.parametrize("env_id", NEW_ENVS)
@pytest.mark.parametrize("policy,opts", [("random", {}),
                                         ("dqlrnd", {"learning_starts": "50", "batch_size": "16",
                                                     "hidden": "16"})])
def test_a_small_collection_passes_the_integrity_checker(env_id, policy, opts):
    did = collect(env_id, policy, 300, 0, f"t/{policy}/{env_id.split('/')[-1].lower()}-v0",
                  options=opts)
    ds = offbench.load_dataset(did)
    check_dataset(ds)
    assert len(ds) == 300 and ds.metadata["env_id"] == env_id
    env = make_env(env_id)
    shape, dtype = env.observation_space.shape, env.observation_space.dtype
    env.close()
    assert ds.obs_shape == shape and ds.observations.dtype == dtype
    assert ds.next_observations.dtype == dtype
    with h5py.File(store.dataset_dir(did) / store.DATA_FILE) as f:
        assert f["observations"].dtype == dtype and f["final_observations"].dtype == dtype
    if policy == "dqlrnd":
        assert ds.metadata["recipe"]["updates"] > 0  # the learner trained on these obs


@pytest.mark.parametrize("env_id", [DOORKEY, FOURROOMS])
def test_minigrid_image_variant_is_the_image_alone_with_minigrid_s_time_limit(env_id):
    env = make_env(env_id)
    obs, _ = env.reset(seed=3)
    assert obs.dtype == np.uint8 and obs.shape == (7, 7, 3)
    minigrid_id, max_steps = MINIGRID_VARIANTS[env_id]
    assert env.spec.max_episode_steps == max_steps == env.unwrapped.max_steps
    assert env.spec.kwargs == {"minigrid_id": minigrid_id}
    # the same observation as MiniGrid's own Dict env gives for the same seed
    import gymnasium as gym

    raw, _ = gym.make(minigrid_id).reset(seed=3)
    np.testing.assert_array_equal(obs, raw["image"])
    env.close()


def test_minigrid_dict_env_is_refused_for_collection_naming_the_image_variant(tmp_path):
    r = run("collect", "--env", "MiniGrid-FourRooms-v0", "--steps", "10", "--id", "t/x-v0",
            "--quiet")
    one_line_error(r, f"collect on {FOURROOMS}")


@pytest.mark.parametrize("env_id,module,extra", [
    ("LunarLander-v3", "Box2D", "box2d"),
    (DOORKEY, "minigrid", "minigrid"),
    ("MiniGrid-DoorKey-5x5-v0", "minigrid", "minigrid"),
])
def test_missing_extra_is_one_line_naming_the_pip(env_id, module, extra, monkeypatch):
    monkeypatch.setitem(sys.modules, module, None)  # what `import module` sees uninstalled
    assert extra_for(env_id) == extra
    with pytest.raises(MissingExtraError, match=rf"pip install 'offbench\[{extra}\]'"):
        make_env(env_id)
    r = run("collect", "--env", env_id, "--steps", "10", "--id", "t/x-v0", "--quiet")
    one_line_error(r, f"pip install 'offbench[{extra}]'")


def test_evaluating_a_minigrid_dataset_without_minigrid_is_one_line(tmp_path, monkeypatch):
    did = collect(DOORKEY, "random", 300, 0, "t/doorkey/random-v0")
    monkeypatch.setitem(sys.modules, "minigrid", None)
    r = run("eval", "--algo", "dql", "--dataset", did, "--seeds", "0", "--steps", "10",
            "--eval-every", "10", "--eval-episodes", "1", "--out", str(tmp_path), *FAST)
    one_line_error(r, "pip install 'offbench[minigrid]'")


def test_an_agent_trains_on_a_tiny_uint8_minigrid_dataset_through_offbench_eval(tmp_path):
    from offbench.agents.base import Transitions

    did = collect(FOURROOMS, "random", 300, 0, "t/fourrooms/random-v0")
    ds = offbench.load_dataset(did)
    data = Transitions.from_dataset(ds)
    # float on the device, flat, values as they are (MiniGrid codes, no /255)
    assert data.obs.dtype.is_floating_point and data.obs.shape == (300, 147)
    np.testing.assert_array_equal(data.obs.numpy(), ds.observations.reshape(300, -1))
    r = run("eval", "--algo", "diql", "--dataset", did, "--seeds", "0", "--steps", "40",
            "--eval-every", "20", "--eval-episodes", "2", "--out", str(tmp_path), "--json",
            *FAST)
    assert r.exit_code == 0, r.output
    import json

    doc = json.loads(r.output)
    (only,) = doc["runs"]
    assert only["seed"] == 0 and 0.0 <= only["final_return"] <= 1.0  # MiniGrid's reward range


def test_evaluating_on_an_env_that_emits_dicts_is_one_line():
    from offbench.envs.evaluate import make_eval_env
    from offbench.errors import OffbenchError

    with pytest.raises(OffbenchError, match="emits Dict observations"):
        make_eval_env("MiniGrid-DoorKey-5x5-v0", 1)
