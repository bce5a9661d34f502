"""The local dataset store under ``OFFBENCH_HOME``.

Layout: ``$OFFBENCH_HOME/datasets/<namespace>/<name>-vN/{data.h5, manifest.json}``,
as Minari lays out ids. A dataset becomes visible only by an atomic rename of a complete,
checked staging folder, done under a file lock so concurrent writers are serialized.

A version is immutable: nothing here ever replaces or removes a folder that does not
hold a valid manifest of the id asked for, short of ``delete(..., force=True)``. A
folder whose manifest is missing, empty or garbled is reported as damaged, never
taken for absent. Only regular files inside the dataset folder are ever opened
(no symlinks, FIFOs or devices), so a hostile manifest cannot hang or escape.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import platformdirs
from filelock import FileLock
from minari.serialization import serialize_space

from offbench.data.dataset import Dataset, next_observations_from
from offbench.data.hdf5 import (
    ARRAYS,
    FORMAT_VERSION,
    PACKED_FORMAT_VERSION,
    check_layout,
    packable,
    read_checked,
    write_h5,
)
from offbench.data.ids import MAX_SEGMENTS, DatasetId, NotInstalledError, join_under, parse_id
from offbench.data.integrity import check_arrays, check_metadata
from offbench.errors import DamagedDataError, InvalidInputError, OffbenchError
from offbench.fs import (
    NotRegularFileError,
    atomic_write,
    fsync_dir,
    make_dirs,
    open_regular,
    remove_stale_temps,
    temp_name,
)
from offbench.fs import staging_dir as fs_staging_dir

DATA_FILE = "data.h5"
MANIFEST = "manifest.json"
MAX_MANIFEST_BYTES = 4 << 20
# No real file is this big; a larger size is a hostile or garbled manifest.
MAX_FILE_BYTES = 1 << 50
_FILE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,99}$")
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


def offbench_home() -> Path:
    """``$OFFBENCH_HOME``, or the per-user data directory."""
    env = os.environ.get("OFFBENCH_HOME")
    return Path(env).expanduser() if env else Path(platformdirs.user_data_dir("offbench"))


def datasets_root() -> Path:
    """``$OFFBENCH_HOME/datasets``; a home that is (or is under) a file is one clear line."""
    root = offbench_home() / "datasets"
    _check_folder_path(root)
    return root


def _check_folder_path(path: Path) -> None:
    """The nearest existing ancestor of ``path`` (itself included) must be a folder."""
    for p in (path, *path.parents):
        try:
            st = os.stat(p)
        except (FileNotFoundError, NotADirectoryError):
            continue
        except OSError as exc:
            raise InvalidInputError(
                f"cannot use OFFBENCH_HOME={offbench_home()}: {p} is not accessible "
                f"({exc.strerror}); fix its permissions or point OFFBENCH_HOME elsewhere"
            ) from None
        if not stat.S_ISDIR(st.st_mode):
            raise InvalidInputError(
                f"cannot use OFFBENCH_HOME={offbench_home()}: {p} is a file, not a folder; "
                "point OFFBENCH_HOME at a folder"
            )
        return


def dataset_dir(dataset_id: str | DatasetId) -> Path:
    """The folder of an id, refused if it would resolve outside the store."""
    return join_under(datasets_root(), dataset_id)


def check_writable() -> Path:
    """Make sure the store can be written before any long work starts; returns its root."""
    root = datasets_root()
    try:
        make_dirs(root)
        probe = root / temp_name("write-probe")
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        os.unlink(probe)
    except OSError as exc:
        raise InvalidInputError(
            f"cannot write to the dataset store {root} ({exc.strerror or exc}); fix its "
            "permissions or point OFFBENCH_HOME at a writable folder"
        ) from None
    return root


@contextlib.contextmanager
def store_lock() -> Iterator[None]:
    """Serialize writers of the store (across processes); clears dead writers' leftovers."""
    root = check_writable()
    with FileLock(str(root / ".lock")):
        # Staging and doomed folders carry their writer's pid: only dead writers' go.
        remove_stale_temps(root)
        yield


@contextlib.contextmanager
def staging_dir() -> Iterator[Path]:
    """A hidden folder on the store's filesystem (so the final rename is atomic),
    removed on any failure: an interrupted write leaves nothing visible."""
    root = check_writable()
    remove_stale_temps(root)
    with fs_staging_dir(root, "install") as tmp:
        yield tmp


# ---- reading files that a manifest names --------------------------------------------


def _open_regular(path: Path) -> int:
    """An fd on ``path`` only if it is a regular file (never following a symlink, never
    blocking on a FIFO); raises DamagedDataError otherwise."""
    try:
        return open_regular(path)
    except FileNotFoundError:
        raise DamagedDataError(f"{path.name} is missing") from None
    except NotRegularFileError:
        raise DamagedDataError(
            f"{path.name} is not a regular file (a device, FIFO or folder)") from None
    except OSError as exc:
        if os.path.islink(path):
            raise DamagedDataError(f"{path.name} is a symlink, not a regular file") from None
        raise DamagedDataError(f"{path.name} cannot be read ({exc.strerror})") from None


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """sha256 of a regular file (links, FIFOs and devices are refused, not read)."""
    h = hashlib.sha256()
    with os.fdopen(_open_regular(Path(path)), "rb") as f:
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


# ---- manifests ----------------------------------------------------------------------


def load_manifest(folder: Path, dataset_id: str | None = None) -> dict[str, Any]:
    """The manifest of ``folder``, checked; DamagedDataError (one line) if it is missing,
    unreadable, not JSON, of the wrong shape or of another id."""
    try:
        with os.fdopen(_open_regular(folder / MANIFEST), "rb") as f:
            raw = f.read(MAX_MANIFEST_BYTES + 1)
    except DamagedDataError as exc:
        raise DamagedDataError(f"its manifest: {exc}") from None
    if len(raw) > MAX_MANIFEST_BYTES:
        raise DamagedDataError(f"its manifest is over {MAX_MANIFEST_BYTES:,} bytes")
    try:
        manifest = json.loads(raw)
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise DamagedDataError("its manifest is empty, not JSON or nested absurdly deep") from None
    _check_manifest(manifest, dataset_id)
    return manifest


def _check_manifest(m: Any, dataset_id: str | None) -> None:
    if not isinstance(m, dict):
        raise DamagedDataError(f"its manifest is a JSON {type(m).__name__}, not an object")
    mid = m.get("id")
    if not isinstance(mid, str):
        raise DamagedDataError(f"its manifest has no id string (id: {mid!r})")
    if dataset_id is not None and mid != dataset_id:
        raise DamagedDataError(f"its manifest names id {mid[:80]!r}, not {dataset_id}")
    files = m.get("files")
    if not isinstance(files, dict) or DATA_FILE not in files:
        raise DamagedDataError(f"its manifest lists no files or no {DATA_FILE}")
    for name, info in files.items():
        if not (_FILE_NAME.match(name) and name != MANIFEST):
            raise DamagedDataError(f"its manifest names a file {name[:80]!r}: only plain names "
                                   "of files inside the dataset folder are allowed")
        size = info.get("size") if isinstance(info, dict) else None
        sha = info.get("sha256") if isinstance(info, dict) else None
        if not (isinstance(size, int) and not isinstance(size, bool)
                and 0 <= size <= MAX_FILE_BYTES and isinstance(sha, str) and _SHA256.match(sha)):
            raise DamagedDataError(f"its manifest entry for {name} needs a size (0 to "
                                   f"{MAX_FILE_BYTES:,} bytes) and a sha256")
    if not isinstance(m.get("metadata", {}), dict):
        raise DamagedDataError("its manifest metadata is not an object")


def read_manifest(path: Path) -> dict[str, Any] | None:
    """The manifest of a folder if it is valid, else None (``load_manifest`` says why)."""
    try:
        return load_manifest(path)
    except DamagedDataError:
        return None


# ---- what the store holds -----------------------------------------------------------


@dataclass(frozen=True)
class Entry:
    """One dataset folder of the store: valid (``manifest``) or damaged (``problem``)."""

    id: str
    path: Path
    manifest: dict[str, Any] | None
    problem: str | None


def scan() -> list[Entry]:
    """Every dataset folder in the store, damaged and unreadable ones included, by id.

    Links are not followed and hidden names (staging folders, the lock) are skipped. A
    folder holding any file is a dataset folder; one holding only folders a namespace.
    """
    root = datasets_root()
    out: list[Entry] = []
    if root.is_dir():
        _scan_into(root, root, 0, out)
    return sorted(out, key=lambda e: e.id)


def _scan_into(root: Path, folder: Path, depth: int, out: list[Entry]) -> None:
    rel = folder.relative_to(root).as_posix()
    try:
        with os.scandir(folder) as it:
            children = [c for c in it if not c.name.startswith(".")]
    except OSError as exc:
        if folder == root:
            raise InvalidInputError(f"cannot read the dataset store {root} ({exc.strerror}); "
                                    "fix its permissions or point OFFBENCH_HOME elsewhere") from None
        out.append(Entry(rel, folder, None, f"unreadable ({exc.strerror})"))
        return
    subdirs = [c for c in children if c.is_dir(follow_symlinks=False)]
    if folder != root and len(subdirs) < len(children):
        out.append(_entry(rel, folder))
    for c in children:
        if c.is_symlink() and c.is_dir():
            name = f"{rel}/{c.name}" if folder != root else c.name
            out.append(Entry(name, Path(c.path), None, "a symlinked folder (not followed)"))
    for c in subdirs:
        if depth + 1 > MAX_SEGMENTS:
            out.append(Entry(f"{rel}/{c.name}", Path(c.path), None, "nested too deep"))
        else:
            _scan_into(root, Path(c.path), depth + 1, out)


def _entry(rel: str, folder: Path) -> Entry:
    try:
        did = str(parse_id(rel))
    except InvalidInputError:
        return Entry(rel, folder, None, "holds files but its path is not a dataset id")
    try:
        return Entry(did, folder, load_manifest(folder, did), None)
    except DamagedDataError as exc:
        return Entry(did, folder, None, str(exc))


def installed_ids() -> list[str]:
    """Ids of every folder in the store that holds a valid manifest of its own id."""
    return [e.id for e in scan() if e.manifest is not None]


def is_installed(dataset_id: str) -> bool:
    """Whether the id's folder holds a valid manifest of that id."""
    did = str(parse_id(dataset_id))
    try:
        load_manifest(dataset_dir(did), did)
    except DamagedDataError:
        return False
    return True


def exists(dataset_id: str) -> bool:
    """Whether anything (a dataset, a damaged one, a stray file) is at the id's path."""
    return os.path.lexists(dataset_dir(dataset_id))


def next_free_version(dataset_id: str) -> str:
    """The first version of this name with nothing at its path."""
    did = parse_id(dataset_id)
    v = did.version
    while exists(str(did.with_version(v))):
        v += 1
    return str(did.with_version(v))


def check_target(dataset_id: str) -> None:
    """Refuse, before any work, an id whose folder already holds something.

    A valid dataset names the next free version; a damaged folder says how to inspect
    and remove it. Nothing is ever replaced silently.
    """
    did = str(parse_id(dataset_id))
    path = dataset_dir(did)
    if not os.path.lexists(path):
        return
    try:
        load_manifest(path, did)
    except DamagedDataError as exc:
        raise DamagedDataError(_occupied(did, path, str(exc))) from None
    raise InvalidInputError(
        f"{did} already exists and versions are immutable; use "
        f"{next_free_version(did)} or `offbench datasets delete {did}` first"
    )


def _occupied(did: str, path: Path, why: str) -> str:
    return (
        f"{path} exists but holds no valid dataset {did} ({why}); nothing was replaced: "
        f"inspect it, then `offbench datasets delete --force {did}` or use "
        f"{next_free_version(did)}"
    )


# ---- installing ---------------------------------------------------------------------


def install_dir(dataset_id: str, staged: Path) -> Path:
    """Check a complete staged folder (manifest, files, content) and move it into place.

    Idempotent for identical content; different content under an existing id is
    refused, naming the next free version (a published version never changes), and a
    folder at that path without a valid dataset is refused, never replaced.
    """
    did = str(parse_id(dataset_id))
    try:
        manifest = load_manifest(staged, did)
    except DamagedDataError as exc:
        raise DamagedDataError(f"refusing to install {did}: {exc}; nothing was installed") from None
    problems = _file_problems(staged, manifest)
    if problems:
        raise DamagedDataError(f"refusing to install {did}: {'; '.join(problems)}; nothing "
                               "was installed")
    _check_content(did, staged, manifest)
    final = dataset_dir(did)
    with store_lock():
        if os.path.lexists(final):
            try:
                existing = load_manifest(final, did)
            except DamagedDataError as exc:
                raise DamagedDataError(_occupied(did, final, str(exc))) from None
            if _same_content(existing, manifest):
                return final
            raise InvalidInputError(
                f"{did} already exists with different content and versions are "
                f"immutable; use the next free version, {next_free_version(did)}"
            )
        make_dirs(final.parent)
        os.replace(staged, final)
        fsync_dir(final.parent)
    return final


def _same_content(a: dict[str, Any], b: dict[str, Any]) -> bool:
    if a.get("content_sha256") and b.get("content_sha256"):
        return a["content_sha256"] == b["content_sha256"]
    return a["files"][DATA_FILE]["sha256"] == b["files"][DATA_FILE]["sha256"]


def _check_content(did: str, folder: Path, manifest: dict[str, Any]) -> None:
    """The strict content check, plus agreement between file, metadata and manifest."""
    try:
        arrays, meta, _, _ = read_checked(folder / DATA_FILE, where=DATA_FILE)
        if isinstance(manifest.get("metadata"), dict):  # what `datasets info` shows
            check_metadata(manifest["metadata"], MANIFEST)
        if meta.get("dataset_id", did) != did:
            raise DamagedDataError(f"its data names id {str(meta['dataset_id'])[:80]!r}")
        digest = manifest.get("content_sha256")
        if digest is not None and digest != _content_digest(arrays):
            raise DamagedDataError("its content digest does not match the manifest")
    except DamagedDataError as exc:
        raise DamagedDataError(f"refusing to install {did}: {exc}; nothing was installed") from None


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
    digest = _content_digest(arrays)  # of the arrays as loaded: packing plays no part
    pack = packable(observation_space, arrays)
    with staging_dir() as tmp:
        write_h5(tmp / DATA_FILE, arrays, meta, pack=pack)
        manifest = {
            "id": did,
            "format": f"offbench-flat/{PACKED_FORMAT_VERSION if pack else FORMAT_VERSION}",
            "content_sha256": digest,
            "files": {
                DATA_FILE: {
                    "sha256": sha256_file(tmp / DATA_FILE),
                    "size": (tmp / DATA_FILE).stat().st_size,
                }
            },
            "metadata": meta,
        }
        atomic_write(tmp / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True))
        return install_dir(did, tmp)


# ---- checking, deleting, loading ----------------------------------------------------


def _file_problems(folder: Path, manifest: dict[str, Any]) -> list[str]:
    problems = []
    for name, info in manifest["files"].items():
        try:
            fd = _open_regular(folder / name)
        except DamagedDataError as exc:
            problems.append(str(exc))
            continue
        with os.fdopen(fd, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size != info["size"]:
                problems.append(f"{name} has {size} bytes, expected {info['size']}")
                continue
            h = hashlib.sha256()
            while block := f.read(1 << 20):
                h.update(block)
        if h.hexdigest() != info["sha256"]:
            problems.append(f"{name} sha256 mismatch")
    return problems


def verify(dataset_id: str, content: bool = False) -> list[str]:
    """Re-hash an installed dataset's files (and with ``content``, re-run the strict
    content check); returns the problems found (empty = ok)."""
    did = str(parse_id(dataset_id))
    path = dataset_dir(did)
    if not os.path.lexists(path):
        return [f"{did} is not installed"]
    try:
        manifest = load_manifest(path, did)
    except DamagedDataError as exc:
        return [str(exc)]
    problems = _file_problems(path, manifest)
    if not problems:
        # Without ``content``, still the array-free layout check: a file that hashes
        # right but is not a dataset (or is truncated) must not be called verified.
        try:
            (read_checked if content else check_layout)(path / DATA_FILE, where=DATA_FILE)
        except DamagedDataError as exc:
            problems.append(str(exc))
    return problems


def delete(dataset_id: str, force: bool = False) -> None:
    """Remove an installed dataset; ``force`` also removes a damaged dataset folder.

    Only a folder inside the store, holding no sub-folders, and (without ``force``)
    a valid manifest of this very id is ever removed.
    """
    did = str(parse_id(dataset_id))
    path = dataset_dir(did)
    if not os.path.lexists(path):
        raise NotInstalledError(f"{did} is not installed, so there is nothing to delete; "
                                "`offbench datasets list` shows what is")
    with store_lock():
        _check_deletable(did, path, force)
        # Renamed first, so a reader never sees a half-deleted folder; the hidden name
        # carries our pid, so a kill here leaves a leftover the next writer clears.
        doomed = datasets_root() / temp_name(path.name, "stage")
        os.replace(path, doomed)
        fsync_dir(path.parent)
        try:
            shutil.rmtree(doomed)
        except OSError as exc:
            raise OffbenchError(
                f"{did} was removed from the store but its files could not all be deleted "
                f"({exc.strerror}); remove {doomed} by hand"
            ) from None


def _check_deletable(did: str, path: Path, force: bool) -> None:
    if path.is_symlink() or not path.is_dir():
        raise InvalidInputError(f"{path} is not a dataset folder (a link or a file); remove "
                                "it by hand if it is yours")
    if any(c.is_dir() and not c.name.startswith(".") for c in path.iterdir()):
        raise InvalidInputError(f"{path} holds sub-folders (other datasets?); delete those "
                                "first or remove it by hand")
    if not force:
        try:
            load_manifest(path, did)
        except DamagedDataError as exc:
            raise DamagedDataError(
                f"{path} holds no valid dataset {did} ({exc}); inspect it, then "
                f"`offbench datasets delete --force {did}`"
            ) from None


def load_installed(dataset_id: str, check: bool = True) -> Dataset:
    """Load an installed offbench dataset: checksums (unless ``check=False``), then the
    strict content check, always."""
    did = str(parse_id(dataset_id))
    path = dataset_dir(did)
    fix = (f"delete it with `offbench datasets delete --force {did}` and download or "
           "collect it again")
    if not os.path.lexists(path):
        raise NotInstalledError(f"{did} is not installed; `offbench datasets list` shows what is")
    try:
        manifest = load_manifest(path, did)
    except DamagedDataError as exc:
        raise DamagedDataError(f"{did} is damaged ({exc}); {fix}") from None
    problems = _file_problems(path, manifest) if check else []
    try:
        if problems:
            raise DamagedDataError("; ".join(problems))
        arrays, meta, obs_space, act_space = read_checked(path / DATA_FILE, where=DATA_FILE)
    except DamagedDataError as exc:
        raise DamagedDataError(f"{did} is damaged ({exc}); {fix}") from None
    meta = {**meta, "sha256": manifest["files"][DATA_FILE]["sha256"]}
    return dataset_from_arrays(did, arrays, obs_space, act_space, meta)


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


# What every dataset records the version of; an env's own package (MinAtar) is added by
# the collector beside these.
CORE_PACKAGES = ("offbench", "numpy", "gymnasium", "h5py", "torch", "minari")


def package_versions() -> dict[str, str]:
    out = {}
    for pkg in CORE_PACKAGES:
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out
