"""Hand-built episodes and small datasets for the data-layer tests."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from offbench.collect.recorder import EpisodeRecorder

OBS_SPACE = gym.spaces.Box(-10.0, 10.0, (2,), np.float32)
ACT_SPACE = gym.spaces.Discrete(3)


def hand_built_arrays() -> dict[str, np.ndarray]:
    """Three episodes: terminated after 3 steps, truncated after 2, one-step terminated."""
    rec = EpisodeRecorder()
    rec.reset([0.0, 0.0])
    rec.step(0, 1.0, [1.0, 0.0], False, False)
    rec.step(1, 1.0, [2.0, 0.0], False, False)
    rec.step(2, 5.0, [3.0, 0.0], True, False)
    rec.reset([0.0, 1.0])
    rec.step(1, -1.0, [0.0, 2.0], False, False)
    rec.step(1, -1.0, [0.0, 3.0], False, True)
    rec.reset([9.0, 9.0])
    rec.step(2, 7.0, [-9.0, -9.0], True, False)
    return rec.arrays()


def write_hand_built(dataset_id: str = "test/hand/built-v0", **meta) -> str:
    from offbench.data import store

    store.write_dataset(
        dataset_id,
        hand_built_arrays(),
        observation_space=OBS_SPACE,
        action_space=ACT_SPACE,
        metadata={"env_id": None, **meta},
    )
    return dataset_id


def collect_random(
    dataset_id: str = "test/cartpole/random-v0", steps: int = 600, seed: int = 0
) -> str:
    from offbench.collect import collect

    return collect("CartPole-v1", "random", steps, seed, dataset_id)


# ---- crafted (hostile or damaged) dataset files ------------------------------------


def valid_metadata(dataset_id: str) -> dict:
    """The metadata ``store.write_dataset`` would record for the hand-built arrays."""
    from minari.serialization import serialize_space

    return {
        "dataset_id": dataset_id,
        "env_id": "CartPole-v1",
        "observation_space": serialize_space(OBS_SPACE),
        "action_space": serialize_space(ACT_SPACE),
        "total_steps": 6,
        "total_episodes": 3,
    }


def write_flat_h5(path, arrays: dict, metadata, hook=None) -> None:
    """An offbench-flat file written by hand (so it can be wrong); ``hook(f)`` runs last,
    with the file open, to add links, external storage and the like."""
    import json

    import h5py

    with h5py.File(path, "w") as f:
        f.attrs["format"] = "offbench-flat"
        f.attrs["format_version"] = 1
        f.attrs["metadata"] = metadata if isinstance(metadata, str) else json.dumps(metadata)
        for name, a in arrays.items():
            f.create_dataset(name, data=a, chunks=True, compression="gzip")
        if hook is not None:
            hook(f)


def manifest_for(dataset_id: str, folder, metadata=None) -> dict:
    """A manifest whose checksums match whatever ``folder/data.h5`` holds."""
    import hashlib

    data = (folder / "data.h5").read_bytes()
    return {
        "id": dataset_id,
        "format": "offbench-flat/1",
        "files": {"data.h5": {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}},
        "metadata": metadata if isinstance(metadata, dict) else {},
    }


def plant_in_store(dataset_id: str, build) -> object:
    """Put a dataset folder straight into the store, checksums right, content from
    ``build(path_of_data_h5)``: what a store holds after an older, laxer offbench."""
    import json

    from offbench.data import store

    folder = store.dataset_dir(dataset_id)
    folder.mkdir(parents=True)
    build(folder / "data.h5")
    (folder / "manifest.json").write_text(json.dumps(manifest_for(dataset_id, folder)))
    return folder


def plant_in_mirror(root, dataset_id: str, build) -> None:
    """A one-dataset ``file://`` mirror at ``root`` whose index matches its crafted files."""
    import hashlib
    import json

    from offbench.data.ids import relative_path

    folder = root / relative_path(dataset_id)
    folder.mkdir(parents=True)
    build(folder / "data.h5")
    (folder / "manifest.json").write_text(json.dumps(manifest_for(dataset_id, folder)))
    files = {}
    for name in ("data.h5", "manifest.json"):
        data = (folder / name).read_bytes()
        files[name] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    index = {"datasets": {dataset_id: {"files": files, "metadata": {}}}}
    (root / "index.json").write_text(json.dumps(index))


def write_budget_cut(dataset_id: str = "test/hand/cut-v0") -> str:
    """Three episodes under a 3-step time limit: terminated after 2 steps (return 2),
    truncated by the time limit after 3 (return 3), then cut by the collection budget
    after 2 (return 20: the largest, so a maximum that counted it would show)."""
    import json

    from offbench.data import store

    rec = EpisodeRecorder()
    rec.reset([0.0, 0.0])
    rec.step(0, 1.0, [1.0, 0.0], False, False)
    rec.step(1, 1.0, [2.0, 0.0], True, False)
    rec.reset([0.0, 1.0])
    for i in range(3):
        rec.step(1, 1.0, [0.0, 2.0 + i], False, i == 2)
    rec.reset([5.0, 5.0])
    rec.step(2, 10.0, [6.0, 5.0], False, False)
    rec.step(2, 10.0, [7.0, 5.0], False, False)  # the budget ends here: the recorder closes it
    spec = {"id": "test/Hand-v0", "max_episode_steps": 3}
    store.write_dataset(dataset_id, rec.arrays(), observation_space=OBS_SPACE,
                        action_space=ACT_SPACE,
                        metadata={"env_id": None, "env_spec": json.dumps(spec)})
    return dataset_id
