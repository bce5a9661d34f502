"""The on-disk format: one flat, chunked, gzip-compressed HDF5 file per dataset.

Arrays are stored contiguously (not one group per episode as Minari does): loading
is then a handful of vectorized reads. Each episode's final observation is stored
separately so next observations are exact at episode ends.

A dataset file may come from an untrusted mirror, so :func:`read_checked` (and
:func:`check_file`, the same check without keeping the arrays) is the one strict
reader, used at install and at load. It refuses anything HDF5 could resolve outside
the checksummed file (external links, soft links, external raw storage, virtual
datasets), filters that could load a plugin, and declared sizes over a cap, all
before a single byte is decompressed; then the metadata, the declared spaces and the
arrays themselves (see :mod:`offbench.data.integrity`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import h5py
import numpy as np

from offbench.data.integrity import check_arrays, check_metadata
from offbench.errors import DamagedDataError, InvalidInputError
from offbench.fs import NotRegularFileError, finish_file, open_regular

FORMAT_NAME = "offbench-flat"
FORMAT_VERSION = 1
ARRAYS = (
    "observations",
    "actions",
    "rewards",
    "terminations",
    "truncations",
    "episode_starts",
    "final_observations",
)
_CHUNK_ROWS = 16384

MAX_BYTES_ENV = "OFFBENCH_MAX_DATASET_BYTES"
DEFAULT_MAX_BYTES = 8 << 30
MAX_METADATA_BYTES = 4 << 20
MAX_OBS_ELEMENTS = 1 << 24
# deflate, shuffle, fletcher32, lzf: built into h5py; any other id makes HDF5 look
# for a plugin library on disk, which a downloaded file must not be able to trigger.
_ALLOWED_FILTERS = {1, 2, 3, 32000}
_DTYPE_KINDS = {
    "observations": "fiub",
    "final_observations": "fiub",
    "actions": "iu",
    "rewards": "fiu",
    "terminations": "b",
    "truncations": "b",
    "episode_starts": "iu",
}


def write_h5(path: Path, arrays: dict[str, np.ndarray], metadata: dict[str, Any]) -> None:
    """Write the arrays and a JSON metadata attribute; byte-reproducible for equal input."""
    # track_times=False keeps the file bytes (and so its sha256) a pure function of the content.
    with h5py.File(path, "w", track_order=True) as f:
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["metadata"] = json.dumps(metadata, sort_keys=True)
        for name in ARRAYS:
            a = np.ascontiguousarray(arrays[name])
            chunks = (min(_CHUNK_ROWS, max(1, a.shape[0])),) + a.shape[1:]
            f.create_dataset(
                name,
                data=a,
                chunks=chunks,
                compression="gzip",
                compression_opts=4,
                shuffle=True,
                track_times=False,
            )
    finish_file(path)


def max_dataset_bytes() -> int:
    """The cap on a dataset's declared (uncompressed) size: ``$OFFBENCH_MAX_DATASET_BYTES``
    or 8 GiB."""
    raw = os.environ.get(MAX_BYTES_ENV)
    if not raw:
        return DEFAULT_MAX_BYTES
    try:
        value = int(raw)
    except ValueError:
        value = -1
    if value <= 0:
        raise InvalidInputError(
            f"{MAX_BYTES_ENV}={raw!r} is not a positive number of bytes; unset it or set "
            "e.g. 17179869184 for 16 GiB"
        )
    return value


def check_file(path: Path, *, max_bytes: int | None = None, where: str | None = None) -> None:
    """Raise ``DamagedDataError`` (one line) unless ``path`` is a sound dataset file."""
    read_checked(path, max_bytes=max_bytes, where=where)


def read_checked(
    path: Path, *, max_bytes: int | None = None, where: str | None = None
) -> tuple[dict[str, np.ndarray], dict[str, Any], gym.spaces.Space, gym.spaces.Discrete]:
    """Every array, the metadata and the two declared spaces, after the strict checks.

    ``where`` names the file in messages (default: its path).
    """
    arrays, meta, obs_space, act_space = _read(path, max_bytes, where, arrays=True)
    check_arrays(arrays, obs_space, act_space, where=where or str(path))
    _check_counts(meta, arrays, where or str(path))
    return arrays, meta, obs_space, act_space


def check_layout(path: Path, *, where: str | None = None) -> None:
    """The checks of :func:`read_checked` that need no array data (file, tags, storage,
    metadata, spaces, shapes): cheap enough for every ``list``, and enough to tell a
    file that is not a dataset, or is truncated, from a sound one."""
    _read(path, None, where, arrays=False)


def _read(path: Path, max_bytes: int | None, where: str | None, *, arrays: bool):
    path = Path(path)
    name = where or str(path)
    cap = max_dataset_bytes() if max_bytes is None else max_bytes
    _check_regular(path, cap, name)
    try:
        with h5py.File(path, "r") as f:
            meta = _check_layout(f, name, cap)
            obs_space = parse_space(meta.get("observation_space"), f"{name}: observation space")
            act_space = parse_space(meta.get("action_space"), f"{name}: action space")
            _check_shapes(f, name, obs_space)
            data = {a: f[a][()] for a in ARRAYS} if arrays else {}
    except (DamagedDataError, InvalidInputError):
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as exc:
        why = " ".join(str(exc).split())[:120]
        raise DamagedDataError(
            f"{name} is damaged or truncated ({type(exc).__name__}: {why})"
        ) from None
    if not isinstance(act_space, gym.spaces.Discrete):
        raise DamagedDataError(f"{name}: action space {act_space} is not Discrete")
    return data, meta, obs_space, act_space


def read_h5(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and metadata of a dataset file, through the strict checks."""
    arrays, meta, _, _ = read_checked(path)
    return arrays, meta


def _check_regular(path: Path, cap: int, name: str) -> None:
    """Open ``path`` the way the store opens any file a manifest names (no symlink
    followed, no FIFO waited on), so h5py only ever opens a readable regular file."""
    try:
        fd = open_regular(path)
    except FileNotFoundError:
        raise DamagedDataError(f"{name} is missing") from None
    except NotRegularFileError:
        raise DamagedDataError(f"{name} is not a regular file (a device, FIFO or folder)") \
            from None
    except OSError as exc:
        why = "a symlink" if os.path.islink(path) else exc.strerror
        raise DamagedDataError(f"{name} cannot be read ({why})") from None
    try:
        size = os.fstat(fd).st_size
    finally:
        os.close(fd)
    if size > cap:
        raise DamagedDataError(
            f"{name} has {size:,} bytes, over the cap of {cap:,}; raise "
            f"{MAX_BYTES_ENV} if you trust it"
        )


def _check_layout(f: h5py.File, path: str, cap: int) -> dict[str, Any]:
    """Tags, metadata and every object's storage, all without reading array data."""
    if f.attrs.get("format") != FORMAT_NAME:
        raise DamagedDataError(f"{path} is not an offbench dataset file (no '{FORMAT_NAME}' tag)")
    if f.attrs.get("format_version") != FORMAT_VERSION:
        raise DamagedDataError(f"{path} has format version {f.attrs.get('format_version')!r}, "
                               f"expected {FORMAT_VERSION}")
    names = set(f.keys())
    if names != set(ARRAYS):
        extra, missing = sorted(names - set(ARRAYS)), sorted(set(ARRAYS) - names)
        raise DamagedDataError(
            f"{path}: " + (f"missing array {missing[0]}" if missing else f"unexpected {extra[0]}")
        )
    declared = 0
    for name in ARRAYS:
        link = f.get(name, getlink=True)
        if not isinstance(link, h5py.HardLink):
            raise DamagedDataError(f"{path}: {name} is a {type(link).__name__}, not stored data")
        declared += _check_storage(f[name], name, path)
    if declared > cap:
        raise DamagedDataError(
            f"{path} declares {declared:,} bytes of arrays, over the cap of {cap:,} (a "
            f"decompression bomb?); raise {MAX_BYTES_ENV} if you trust it"
        )
    return _metadata(f, path)


def _check_storage(dset: Any, name: str, path: str) -> int:
    """Declared bytes of one array; refuses storage outside the file and odd dtypes."""
    if not isinstance(dset, h5py.Dataset):
        raise DamagedDataError(f"{path}: {name} is a group, not an array")
    if dset.is_virtual:
        raise DamagedDataError(f"{path}: {name} is a virtual dataset (data in other files)")
    if dset.external:
        raise DamagedDataError(f"{path}: {name} keeps its data in an external file")
    plist = dset.id.get_create_plist()
    for i in range(plist.get_nfilters()):
        fid = plist.get_filter(i)[0]
        if fid not in _ALLOWED_FILTERS:
            raise DamagedDataError(f"{path}: {name} uses HDF5 filter {fid}, which offbench "
                                   "does not read (only gzip, lzf, shuffle, fletcher32)")
    dt = dset.dtype
    if dt.kind not in _DTYPE_KINDS[name] or dt.itemsize > 8 or dt.subdtype or dt.names:
        raise DamagedDataError(f"{path}: {name} has dtype {dt}, expected "
                               f"{_kind_words(_DTYPE_KINDS[name])}")
    if h5py.check_vlen_dtype(dt) is not None or h5py.check_string_dtype(dt) is not None:
        raise DamagedDataError(f"{path}: {name} has a variable-length dtype")
    return math.prod(dset.shape or (1,)) * dt.itemsize


def _kind_words(kinds: str) -> str:
    words = {"f": "floats", "i": "integers", "u": "integers", "b": "booleans"}
    return " or ".join(dict.fromkeys(words[k] for k in kinds))


def _metadata(f: h5py.File, path: str) -> dict[str, Any]:
    if "metadata" not in f.attrs:
        raise DamagedDataError(f"{path} has no metadata attribute")
    if f.attrs.get_id("metadata").get_storage_size() > MAX_METADATA_BYTES:
        raise DamagedDataError(f"{path}: its metadata is over {MAX_METADATA_BYTES:,} bytes")
    raw = f.attrs["metadata"]
    try:
        meta = json.loads(raw.decode() if isinstance(raw, bytes) else str(raw))
    except (ValueError, UnicodeDecodeError, RecursionError):
        meta = None
    if not isinstance(raw, (str, bytes)) or not isinstance(meta, dict):
        raise DamagedDataError(f"{path}: its metadata is not a JSON object")
    check_metadata(meta, path)
    return meta


def parse_space(raw: Any, where: str) -> gym.spaces.Space:
    """A Box or Discrete space from Minari's JSON form, refusing what would allocate
    unbounded memory or does not describe a flat array."""
    try:
        d = json.loads(raw) if isinstance(raw, str) else raw
        kind = d.get("type") if isinstance(d, dict) else None
        if kind == "Discrete":
            n, start = d.get("n"), d.get("start", 0)
            if not (_is_int(n) and _is_int(start) and 1 <= n <= 2**31 and abs(start) <= 2**31):
                raise ValueError("n/start")
            return gym.spaces.Discrete(n, start=start)
        if kind == "Box":
            shape = d.get("shape")
            if not (isinstance(shape, list) and len(shape) <= 8
                    and all(_is_int(s) and s >= 0 for s in shape)
                    and math.prod(shape) <= MAX_OBS_ELEMENTS):
                raise ValueError("shape")
            dtype = np.dtype(d.get("dtype"))
            if dtype.kind not in "fiu":
                raise ValueError("dtype")
            low, high = np.asarray(d.get("low"), dtype), np.asarray(d.get("high"), dtype)
            if low.size not in (1, math.prod(shape)) or high.size not in (1, math.prod(shape)):
                raise ValueError("bounds")
            return gym.spaces.Box(low.reshape(shape) if low.size > 1 else low.item(),
                                  high.reshape(shape) if high.size > 1 else high.item(),
                                  tuple(shape), dtype)
    except (ValueError, TypeError, OverflowError, AttributeError, RecursionError):
        pass
    raise DamagedDataError(f"{where} is missing or is not a valid Box or Discrete space")


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _check_shapes(f: h5py.File, path: str, obs_space: gym.spaces.Space) -> None:
    """Consistent lengths and the declared observation shape, from the declared shapes."""
    n = f["actions"].shape[0] if f["actions"].ndim == 1 else None
    if not n:
        raise DamagedDataError(f"{path}: actions must be a non-empty 1-d array")
    for name in ("rewards", "terminations", "truncations"):
        if f[name].shape != (n,):
            raise DamagedDataError(f"{path}: {name} has shape {f[name].shape}, expected ({n},)")
    e = f["episode_starts"].shape
    if len(e) != 1 or not 1 <= e[0] <= n:
        raise DamagedDataError(f"{path}: episode_starts has shape {e}, expected (E,), 1<=E<={n}")
    want = tuple(obs_space.shape or ())
    for name, rows in (("observations", n), ("final_observations", e[0])):
        if f[name].shape != (rows, *want):
            raise DamagedDataError(f"{path}: {name} has shape {f[name].shape}, expected "
                                   f"{(rows, *want)} from the observation space")


def _check_counts(meta: dict[str, Any], arrays: dict[str, np.ndarray], path: str) -> None:
    for key, actual in (("total_steps", arrays["actions"].shape[0]),
                        ("total_episodes", arrays["episode_starts"].shape[0])):
        if key in meta and meta[key] != actual:
            raise DamagedDataError(f"{path}: metadata says {key}={meta[key]!r}, the file "
                                   f"holds {actual}")
