"""The local dataset store under ``OFFBENCH_HOME``.

Layout: ``$OFFBENCH_HOME/datasets/<namespace>/<name>-vN/{data.h5, manifest.json}``,
as Minari lays out ids. A folder without a manifest whose checksums match counts
as absent: a dataset becomes visible only by an atomic rename of a complete temp
folder, done under a file lock so concurrent writers are serialized.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import platformdirs
from filelock import FileLock
from minari.serialization import deserialize_space, serialize_space

from offbench.data.dataset import Dataset, next_observations_from
from offbench.data.hdf5 import ARRAYS, read_h5, write_h5
from offbench.data.ids import DatasetId, parse_id
from offbench.data.integrity import check_arrays
from offbench.errors import OffbenchError

DATA_FILE = "data.h5"
MANIFEST = "manifest.json"


def offbench_home() -> Path:
    """``$OFFBENCH_HOME``, or the per-user data directory."""
    env = os.environ.get("OFFBENCH_HOME")
    return Path(env).expanduser() if env else Path(platformdirs.user_data_dir("offbench"))


def datasets_root() -> Path:
    return offbench_home() / "datasets"


def dataset_dir(dataset_id: str | DatasetId) -> Path:
    did = parse_id(dataset_id) if isinstance(dataset_id, str) else dataset_id
    base = datasets_root()
    if did.namespace:
        base = base.joinpath(*did.namespace.split("/"))
    return base / f"{did.name}-v{did.version}"


@contextlib.contextmanager
def store_lock() -> Iterator[None]:
    """Serialize writers of the store (across processes)."""
    root = datasets_root()
    root.mkdir(parents=True, exist_ok=True)
    with FileLock(str(root / ".lock")):
        yield


@contextlib.contextmanager
def staging_dir() -> Iterator[Path]:
    """A temp folder on the store's filesystem (so the final rename is atomic),
    removed on any failure: an interrupted write leaves nothing visible."""
    root = datasets_root()
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=root))
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def _content_digest(arrays: dict[str, np.ndarray]) -> str:
    """Digest of the transitions themselves, independent of file encoding."""
    h = hashlib.sha256()
    for name in ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def read_manifest(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads((path / MANIFEST).read_text())
    except (OSError, ValueError):
        return None


def is_installed(dataset_id: str) -> bool:
    return read_manifest(dataset_dir(dataset_id)) is not None


def installed_ids() -> list[str]:
    """Ids of every folder in the store that holds a manifest."""
    root = datasets_root()
    if not root.exists():
        return []
    ids = []
    for manifest in root.rglob(MANIFEST):
        if any(part.startswith(".") for part in manifest.relative_to(root).parts):
            continue
        m = read_manifest(manifest.parent)
        if m and "id" in m:
            ids.append(m["id"])
    return sorted(ids)


def next_free_version(dataset_id: str) -> str:
    did = parse_id(dataset_id)
    v = did.version
    while is_installed(str(did.with_version(v))):
        v += 1
    return str(did.with_version(v))


def install_dir(dataset_id: str, staged: Path) -> Path:
    """Atomically move a complete staged folder (data + manifest) into place.

    Idempotent for identical content; different content under an existing id is
    refused, naming the next free version (a published version never changes).
    """
    manifest = read_manifest(staged)
    if manifest is None:
        raise RuntimeError(f"staged folder {staged} has no manifest")
    final = dataset_dir(dataset_id)
    with store_lock():
        existing = read_manifest(final)
        if existing is not None:
            if existing.get("content_sha256") == manifest.get("content_sha256"):
                return final
            raise OffbenchError(
                f"{dataset_id} already exists with different content and versions are "
                f"immutable; use the next free version, {next_free_version(dataset_id)}"
            )
        if final.exists():  # a leftover without a manifest counts as absent
            shutil.rmtree(final)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.replace(staged, final)
    return final


def write_dataset(
    dataset_id: str,
    arrays: dict[str, np.ndarray],
    *,
    observation_space: gym.spaces.Space,
    action_space: gym.spaces.Space,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Check, write and install a dataset; returns its folder.

    ``arrays`` is what ``EpisodeRecorder.arrays()`` returns. ``metadata`` uses
    Minari's field names (``env_id``/``env_spec``, ``algorithm_name``,
    ``ref_min_score``, ``ref_max_score``, ...) plus provenance (``recipe``, ``seed``).
    """
    did = str(parse_id(dataset_id))
    check_arrays(arrays, observation_space, action_space, where=did)
    meta = dict(metadata or {})
    meta.update(
        dataset_id=did,
        observation_space=serialize_space(observation_space),
        action_space=serialize_space(action_space),
        total_steps=int(arrays["actions"].shape[0]),
        total_episodes=int(arrays["episode_starts"].shape[0]),
    )
    meta.setdefault("versions", package_versions())
    digest = _content_digest(arrays)
    with staging_dir() as tmp:
        write_h5(tmp / DATA_FILE, arrays, meta)
        manifest = {
            "id": did,
            "format": "offbench-flat/1",
            "content_sha256": digest,
            "files": {
                DATA_FILE: {
                    "sha256": sha256_file(tmp / DATA_FILE),
                    "size": (tmp / DATA_FILE).stat().st_size,
                }
            },
            "metadata": meta,
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True))
        return install_dir(did, tmp)


def verify(dataset_id: str) -> list[str]:
    """Re-hash an installed dataset's files; returns the problems found (empty = ok)."""
    path = dataset_dir(dataset_id)
    manifest = read_manifest(path)
    if manifest is None:
        return [f"{dataset_id} is not installed"]
    problems = []
    for name, info in manifest["files"].items():
        f = path / name
        if not f.exists():
            problems.append(f"{name} is missing")
        elif f.stat().st_size != info["size"]:
            problems.append(f"{name} has {f.stat().st_size} bytes, expected {info['size']}")
        elif sha256_file(f) != info["sha256"]:
            problems.append(f"{name} sha256 mismatch")
    return problems


def delete(dataset_id: str) -> None:
    path = dataset_dir(dataset_id)
    if not path.exists():
        raise OffbenchError(
            f"{dataset_id} is not installed; `offbench datasets list` shows what is"
        )
    with store_lock():
        # Rename first so a reader never sees a half-deleted folder.
        doomed = path.with_name(f".del-{path.name}-{os.getpid()}")
        os.replace(path, doomed)
        shutil.rmtree(doomed, ignore_errors=True)


def load_installed(dataset_id: str, check: bool = True) -> Dataset:
    """Load an installed offbench dataset, verifying its checksums first."""
    path = dataset_dir(dataset_id)
    manifest = read_manifest(path)
    if manifest is None:
        raise OffbenchError(f"{dataset_id} is not installed")
    if check:
        problems = verify(dataset_id)
        if problems:
            raise OffbenchError(
                f"{dataset_id} is damaged ({'; '.join(problems)}); delete it with "
                f"`offbench datasets delete {dataset_id}` and download or collect it again"
            )
    arrays, meta = read_h5(path / DATA_FILE)
    meta = {**meta, "sha256": manifest["files"][DATA_FILE]["sha256"]}
    return dataset_from_arrays(
        dataset_id,
        arrays,
        deserialize_space(meta["observation_space"]),
        deserialize_space(meta["action_space"]),
        meta,
    )


def dataset_from_arrays(dataset_id, arrays, observation_space, action_space, meta) -> Dataset:
    """Build the Q-learning view (exact next observations) from stored arrays."""
    starts = arrays["episode_starts"].astype(np.int64)
    return Dataset(
        id=dataset_id,
        observations=arrays["observations"],
        actions=arrays["actions"].astype(np.int64),
        rewards=arrays["rewards"].astype(np.float32),
        next_observations=next_observations_from(
            arrays["observations"], arrays["final_observations"], starts
        ),
        terminations=arrays["terminations"].astype(bool),
        truncations=arrays["truncations"].astype(bool),
        episode_starts=starts,
        observation_space=observation_space,
        action_space=action_space,
        metadata=meta,
    )


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("offbench", "numpy", "gymnasium", "h5py", "torch", "minari"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out
