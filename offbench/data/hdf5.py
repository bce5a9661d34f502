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

Binary observations (a ``Box(0, 1, shape, uint8)`` space, MinAtar's) are stored bit-packed,
a file of format version 2: each row of ``observations`` and ``final_observations`` is
``np.packbits`` of the observation flattened in C order (NumPy's big bit order, zero
padding), so a (10, 10, 4) observation takes 50 bytes instead of 400; each of the two
arrays carries the attributes ``packing = "packbits"`` and ``unpacked_shape``. Readers
unpack, so every caller sees the same uint8 arrays as from an unpacked file. Every other
file stays version 1, byte for byte as before.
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
# The same arrays with binary observations bit-packed. An offbench that predates packing
# refuses such a file by its version, rather than misreading the packed rows.
PACKED_FORMAT_VERSION = 2
PACKING = "packbits"
OBSERVATION_ARRAYS = ("observations", "final_observations")
_PACKING_ATTRS = {"packing", "unpacked_shape"}
_MAX_ATTR_BYTES = 1024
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


def write_h5(path: Path, arrays: dict[str, np.ndarray], metadata: dict[str, Any], *,
             pack: bool = False) -> None:
    """Write the arrays and a JSON metadata attribute; byte-reproducible for equal input.

    ``pack`` stores the observation arrays bit-packed (they must hold only 0 and 1; see
    :func:`packable`) in a format-version-2 file.
    """
    # track_times=False keeps the file bytes (and so its sha256) a pure function of the content.
    with h5py.File(path, "w", track_order=True) as f:
        f.attrs["format"] = FORMAT_NAME
        f.attrs["format_version"] = PACKED_FORMAT_VERSION if pack else FORMAT_VERSION
        f.attrs["metadata"] = json.dumps(metadata, sort_keys=True)
        for name in ARRAYS:
            a = np.ascontiguousarray(arrays[name])
            packed = pack and name in OBSERVATION_ARRAYS
            stored = pack_bits(a) if packed else a
            chunks = (min(_CHUNK_ROWS, max(1, stored.shape[0])),) + stored.shape[1:]
            # No handle kept: an array left open while the next is created moves HDF5's
            # allocations, and so would change the bytes of every unpacked file.
            f.create_dataset(
                name,
                data=stored,
                chunks=chunks,
                compression="gzip",
                compression_opts=4,
                shuffle=True,
                track_times=False,
            )
            if packed:
                f[name].attrs["packing"] = PACKING
                f[name].attrs["unpacked_shape"] = np.asarray(a.shape[1:], dtype=np.int64)
    finish_file(path)


def binary_space(space: gym.spaces.Space) -> bool:
    """Whether ``space`` is a uint8 Box with bounds 0 and 1 everywhere."""
    return (isinstance(space, gym.spaces.Box) and space.dtype == np.uint8
            and bool(np.all(space.low == 0)) and bool(np.all(space.high == 1)))


def packable(space: gym.spaces.Space, arrays: dict[str, np.ndarray]) -> bool:
    """Whether a dataset's observations are stored bit-packed: a binary space and uint8
    arrays (which the integrity check has already bounded to 0 and 1)."""
    return binary_space(space) and all(arrays[n].dtype == np.uint8 for n in OBSERVATION_ARRAYS)


def pack_bits(obs: np.ndarray) -> np.ndarray:
    """(N, *shape) 0/1 uint8 -> (N, ceil(prod(shape) / 8)) uint8, each row packed."""
    if obs.size and obs.max() > 1:
        raise ValueError("only 0/1 observations can be bit-packed")
    return np.packbits(obs.reshape(obs.shape[0], -1), axis=1)


def unpack_bits(packed: np.ndarray, shape: tuple[int, ...], name: str, where: str) -> np.ndarray:
    """The inverse of :func:`pack_bits`; set padding bits are damage (a packed file has
    one encoding per content, so equal data means equal bytes)."""
    size = math.prod(shape)
    bits = np.unpackbits(packed, axis=1)
    if bits[:, size:].any():
        raise DamagedDataError(f"{where}: {name} has padding bits set beyond its "
                               f"{size} packed values")
    return np.ascontiguousarray(bits[:, :size]).reshape(packed.shape[0], *shape)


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
            meta, packed = _check_layout(f, name, cap)
            obs_space = parse_space(meta.get("observation_space"), f"{name}: observation space")
            act_space = parse_space(meta.get("action_space"), f"{name}: action space")
            if packed:
                _check_packing(f, name, obs_space)
            _check_shapes(f, name, obs_space, packed)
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
    if packed and data:
        for a in OBSERVATION_ARRAYS:
            data[a] = unpack_bits(data[a], tuple(obs_space.shape), a, name)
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


def _check_layout(f: h5py.File, path: str, cap: int) -> tuple[dict[str, Any], bool]:
    """Tags, metadata and every object's storage, all without reading array data; returns
    the metadata and whether the observations are bit-packed."""
    if f.attrs.get("format") != FORMAT_NAME:
        raise DamagedDataError(f"{path} is not an offbench dataset file (no '{FORMAT_NAME}' tag)")
    version = f.attrs.get("format_version")
    if version not in (FORMAT_VERSION, PACKED_FORMAT_VERSION):
        raise DamagedDataError(f"{path} has format version {version!r}, expected "
                               f"{FORMAT_VERSION} or {PACKED_FORMAT_VERSION}")
    packed = version == PACKED_FORMAT_VERSION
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
        declared += _check_storage(f[name], name, path, packed and name in OBSERVATION_ARRAYS)
    if declared > cap:
        raise DamagedDataError(
            f"{path} declares {declared:,} bytes of arrays, over the cap of {cap:,} (a "
            f"decompression bomb?); raise {MAX_BYTES_ENV} if you trust it"
        )
    return _metadata(f, path), packed


def _check_storage(dset: Any, name: str, path: str, packed: bool = False) -> int:
    """Declared bytes of one array (a packed one's once unpacked: 8 per stored byte);
    refuses storage outside the file and odd dtypes."""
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
    if packed and dt != np.uint8:
        raise DamagedDataError(f"{path}: {name} is bit-packed but has dtype {dt}, not uint8")
    return math.prod(dset.shape or (1,)) * dt.itemsize * (8 if packed else 1)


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


def _check_packing(f: h5py.File, path: str, obs_space: gym.spaces.Space) -> None:
    """A packed file's two observation arrays say how they are packed, and into what: the
    declared space's shape, which must be binary (only 0/1 values can be packed)."""
    if not binary_space(obs_space):
        raise DamagedDataError(f"{path}: its observations are bit-packed, but the observation "
                               f"space {obs_space} is not a 0/1 uint8 Box")
    want = tuple(obs_space.shape)
    for name in OBSERVATION_ARRAYS:
        attrs = f[name].attrs
        if set(attrs) != _PACKING_ATTRS:
            raise DamagedDataError(f"{path}: bit-packed {name} needs exactly the attributes "
                                   f"{sorted(_PACKING_ATTRS)}, it has {sorted(attrs)[:4]}")
        if any(attrs.get_id(k).get_storage_size() > _MAX_ATTR_BYTES for k in _PACKING_ATTRS):
            raise DamagedDataError(f"{path}: {name}'s packing attributes are oversized")
        packing = attrs["packing"]
        packing = packing.decode() if isinstance(packing, bytes) else packing
        if packing != PACKING:
            raise DamagedDataError(f"{path}: {name} is packed as {str(packing)[:40]!r}; "
                                   f"offbench reads {PACKING!r} only")
        shape = np.asarray(attrs["unpacked_shape"])
        if shape.dtype.kind not in "iu" or shape.ndim != 1 or tuple(shape.tolist()) != want:
            raise DamagedDataError(f"{path}: {name}'s unpacked shape {shape.tolist()} is not "
                                   f"the observation space's {list(want)}")


def _check_shapes(f: h5py.File, path: str, obs_space: gym.spaces.Space,
                  packed: bool = False) -> None:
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
    if packed:  # one row of ceil(values / 8) bytes per observation
        want = (-(-math.prod(want) // 8),)
    for name, rows in (("observations", n), ("final_observations", e[0])):
        if f[name].shape != (rows, *want):
            raise DamagedDataError(f"{path}: {name} has shape {f[name].shape}, expected "
                                   f"{(rows, *want)} from the observation space"
                                   + (" (bit-packed)" if packed else ""))


def _check_counts(meta: dict[str, Any], arrays: dict[str, np.ndarray], path: str) -> None:
    for key, actual in (("total_steps", arrays["actions"].shape[0]),
                        ("total_episodes", arrays["episode_starts"].shape[0])):
        if key in meta and meta[key] != actual:
            raise DamagedDataError(f"{path}: metadata says {key}={meta[key]!r}, the file "
                                   f"holds {actual}")
