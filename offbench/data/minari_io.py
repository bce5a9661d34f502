"""Minari interop, both ways, through Minari's public API.

Export writes a real Minari dataset with ``minari.create_dataset_from_buffers``, built in a
hidden staging folder under Minari's root and renamed into place, so a failed or killed
export leaves nothing half-made. Import reads any local Minari dataset with a discrete action
space through ``minari.load_dataset``, checks every episode (shapes, dtypes, lengths) and
flattens them into offbench's arrays; a foreign dataset that cannot be read says why.
Observations keep their native dtype (uint8 stays uint8; floats become float32), so a uint8
dataset round-trips bit for bit; a Dict observation space is flattened as
:class:`DictFlattening` documents.
"""

from __future__ import annotations

import contextlib
import errno
import itertools
import os
import stat
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
from minari.data_collector import EpisodeBuffer
from minari.dataset.minari_dataset import DATASET_ID_RE

from offbench import fs
from offbench.data.dataset import Dataset
from offbench.data.dataset import native_observations as native
from offbench.data.hdf5 import max_dataset_bytes
from offbench.data.integrity import check_dataset
from offbench.data.store import CORE_PACKAGES
from offbench.errors import DamagedDataError, InvalidInputError, OffbenchError, UnknownIdError

_MINARI_META = ("algorithm_name", "author", "author_email", "code_permalink", "description")
_NAMESPACE_FILE = "namespace_metadata.json"  # Minari's marker of a namespace folder
# What reading a damaged HDF5 file or its metadata raises inside h5py and Minari.
_READ_ERRORS = (OSError, KeyError, ValueError, TypeError, IndexError, AttributeError,
                RuntimeError)
_ENV_LOCK = threading.Lock()
_MAX_DEPTH = 8  # folders below Minari's root (namespaces) and below a dataset's folder
_MAX_JSON_BYTES = 4 << 20


def minari_root() -> Path:
    """Where Minari keeps local datasets (``MINARI_DATASETS_PATH`` or ~/.minari/datasets)."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


def local_minari_ids() -> list[str]:
    """Ids of the local Minari datasets: folders holding a ``data`` folder, as Minari lays
    them out. Damaged ones are listed too, so loading one says what is wrong with it
    (``minari.list_local_datasets`` skips them, or raises on a folder name it cannot parse)."""
    root = minari_root()
    ids: list[str] = []

    def walk(folder: Path, rel: str, depth: int) -> None:
        try:
            if rel and (folder / "data").is_dir():
                ids.append(rel)
                return
            children = sorted(folder.iterdir())
        except OSError:
            # Unreadable: listed (when it may be a dataset) so loading it says why,
            # never a failure of the whole listing.
            if rel:
                ids.append(rel)
            return
        for child in children:
            if (depth < _MAX_DEPTH and child.is_dir() and not child.is_symlink()
                    and not child.name.startswith(".")):
                walk(child, f"{rel}/{child.name}" if rel else child.name, depth + 1)

    if root.is_dir():
        walk(root, "", 0)
    return sorted(ids)


def _check_files(minari_id: str) -> None:
    """Before Minari opens anything: the dataset folder holds only folders and regular
    files of sane sizes (a FIFO or a link to /dev/zero as metadata.json would hang the
    reader, a huge one fill the memory)."""
    folder = minari_root().joinpath(*minari_id.split("/"))
    cap, total, stack = max_dataset_bytes(), 0, [(folder, 0)]
    while stack:
        here, depth = stack.pop()
        try:
            entries = list(os.scandir(here))
        except OSError as exc:
            raise _damaged(minari_id, f"{here.name} cannot be read ({exc.strerror})") from None
        for e in entries:
            st = e.stat(follow_symlinks=False)
            name = Path(e.path).relative_to(folder).as_posix()
            if e.is_dir(follow_symlinks=False) and depth < _MAX_DEPTH:
                stack.append((Path(e.path), depth + 1))
            elif not e.is_file(follow_symlinks=False):
                raise _damaged(minari_id, f"{name} is not a regular file (a link, device, "
                               "pipe or a folder nested too deep)")
            elif e.name.endswith(".json") and st.st_size > _MAX_JSON_BYTES:
                raise _damaged(minari_id, f"{name} is over {_MAX_JSON_BYTES:,} bytes")
            total += st.st_size
    if total > cap:
        raise _damaged(minari_id, f"it holds {total:,} bytes, over the cap of {cap:,} (raise "
                       "OFFBENCH_MAX_DATASET_BYTES if you trust it)")


def check_minari_id(minari_id: str) -> str:
    """Refuse an id Minari cannot store (its own ``(namespace/)name-vN`` rule, namespaces of
    two characters or more) or one whose segments would leave Minari's folder."""
    m = DATASET_ID_RE.fullmatch(minari_id) if isinstance(minari_id, str) else None
    parts = minari_id.split("/") if m else []
    if not m or m.group("version") is None or any(p in ("", ".", "..") for p in parts):
        raise InvalidInputError(
            f"'{minari_id}' is not a Minari dataset id: Minari needs (namespace/)name-vN with "
            "letters, digits, '-' and '_' only, and namespaces of two characters or more; "
            "pass another with --minari-id"
        )
    return minari_id


# ---- export ---------------------------------------------------------------------------


def export_to_minari(ds: Dataset, minari_id: str | None = None) -> str:
    """Write ``ds`` as a Minari dataset; returns the Minari id."""
    target = check_minari_id(minari_id or ds.id)
    root = minari_root()
    _check_root(root)
    final = root.joinpath(*target.split("/"))
    if os.path.lexists(final):
        raise _exists(target)
    buffers = _episode_buffers(ds)
    refs = {}
    if ds.ref_min_score is not None and ds.ref_max_score is not None:
        refs = {"ref_min_score": float(ds.ref_min_score), "ref_max_score": float(ds.ref_max_score)}
    with fs.staging_dir(root, "minari-export") as staged:
        with _minari_datasets_path(staged), warnings.catch_warnings():
            # Minari warns when no contact e-mail or separate eval env is given; neither applies.
            warnings.filterwarnings("ignore", message=".*(author_email|eval_env).*")
            _create(target, buffers, ds, refs)
        _move_into_place(staged, root, target)
    return target


def _check_root(root: Path) -> None:
    """Minari's root, or its nearest existing ancestor, must be a folder: one clear line
    before any work, not a traceback from the staging folder."""
    for p in (root, *root.parents):
        try:
            st = os.stat(p)
        except (FileNotFoundError, NotADirectoryError):
            continue
        if not stat.S_ISDIR(st.st_mode):
            raise InvalidInputError(
                f"cannot export to Minari's folder {root}: {p} is a file, not a folder; "
                "point MINARI_DATASETS_PATH at a folder"
            )
        return


def _exists(target: str) -> OffbenchError:
    return OffbenchError(
        f"Minari dataset {target} already exists; pass another id with --minari-id "
        f"or remove it with `minari delete {target}`"
    )


def _episode_buffers(ds: Dataset) -> list:
    buffers = []
    for i, (s, e) in enumerate(zip(ds.episode_starts, ds.episode_ends, strict=True)):
        # Minari episodes carry T+1 observations: the final one is the last next_obs.
        obs = np.concatenate([ds.observations[s:e], ds.next_observations[e - 1 : e]])
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=obs,
                actions=ds.actions[s:e],
                rewards=ds.rewards[s:e].tolist(),
                terminations=ds.terminations[s:e].tolist(),
                truncations=ds.truncations[s:e].tolist(),
            )
        )
    return buffers


@contextlib.contextmanager
def _minari_datasets_path(path: Path) -> Iterator[None]:
    """Point Minari's root at ``path`` for the duration (Minari reads it on every call).

    The lock keeps two exports in one process from swapping each other's root; the
    variable is process-wide, so nothing else in offbench touches Minari meanwhile.
    """
    with _ENV_LOCK:
        old = os.environ.get("MINARI_DATASETS_PATH")
        os.environ["MINARI_DATASETS_PATH"] = str(path)
        try:
            yield
        finally:
            if old is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old


def _create(target: str, buffers: list, ds: Dataset, refs: dict) -> None:
    meta = ds.metadata
    try:
        minari.create_dataset_from_buffers(
            dataset_id=target,
            buffer=buffers,
            env=meta.get("env_id") or None,
            observation_space=ds.observation_space,
            action_space=ds.action_space,
            algorithm_name=meta.get("algorithm_name") or "unknown",
            code_permalink=meta.get("code_permalink"),
            author=meta.get("author") or "offbench",
            description=meta.get("description") or f"Exported by offbench from {ds.id}",
            requirements=env_requirements(meta) or None,
            **refs,
        )
    except OSError:
        raise  # a full or read-only disk: the CLI says so in one line
    except OffbenchError:
        raise  # Minari makes the env: ours already says what is wrong (an extra to install)
    except Exception as exc:  # Minari's own checks of ids, spaces and episodes
        raise InvalidInputError(
            f"Minari refused to write {target} from {ds.id} ({type(exc).__name__}: {exc}); "
            "nothing was written"
        ) from None


def env_requirements(meta: dict) -> list[str]:
    """The pinned env packages of a dataset (``minatar==1.0.15``): Minari's ``requirements``,
    which its ``recover_environment`` checks against what is installed."""
    versions = meta.get("versions")
    versions = versions if isinstance(versions, dict) else {}
    return [f"{k}=={v}" for k, v in sorted(versions.items())
            if k not in CORE_PACKAGES and isinstance(k, str) and isinstance(v, str)]


def _move_into_place(staged: Path, root: Path, target: str) -> None:
    """Rename the finished dataset folder out of staging, then give every namespace above it
    Minari's marker file if it lacks one (as ``create_namespace`` would have)."""
    parts = target.split("/")
    final = root.joinpath(*parts)
    fs.make_dirs(final.parent)
    if os.path.lexists(final):
        raise _exists(target)
    try:
        os.rename(staged.joinpath(*parts), final)
    except OSError as exc:
        if exc.errno in (errno.EEXIST, errno.ENOTEMPTY):  # another export won the race
            raise _exists(target) from None
        raise
    for depth in range(1, len(parts)):
        marker = staged.joinpath(*parts[:depth], _NAMESPACE_FILE)
        dest = root.joinpath(*parts[:depth], _NAMESPACE_FILE)
        if marker.is_file() and not dest.exists():
            fs.atomic_write(dest, marker.read_bytes())


# ---- import ---------------------------------------------------------------------------


def load_minari(minari_id: str) -> Dataset:
    """Load a local Minari dataset into offbench's flat view; a damaged one is one line."""
    _check_files(minari_id)
    try:
        mds = minari.load_dataset(minari_id)
    except FileNotFoundError:
        raise UnknownIdError(
            f"no local Minari dataset {minari_id} under {minari_root()}; "
            "`offbench datasets list` shows what is available"
        ) from None
    except _READ_ERRORS as exc:
        raise _damaged(minari_id, "it cannot be opened", exc) from None
    if not isinstance(mds.action_space, gym.spaces.Discrete):
        raise InvalidInputError(
            f"Minari dataset {minari_id} has action space {mds.action_space}, not Discrete; "
            "offbench handles discrete-action datasets only"
        )
    flat = DictFlattening(mds.observation_space, minari_id) \
        if isinstance(mds.observation_space, gym.spaces.Dict) else None
    if flat is None and not isinstance(mds.observation_space, gym.spaces.Box):
        raise InvalidInputError(
            f"Minari dataset {minari_id} has observation space {mds.observation_space}; "
            "offbench reads a Box, or a Dict of Box / Discrete / Text entries"
        )
    arrays = _read_episodes(mds, minari_id, flat)
    meta = _metadata(mds, minari_id)
    if flat is not None:
        meta["observation_flattening"] = flat.record()
    ds = Dataset(
        id=minari_id,
        **arrays,
        observation_space=flat.space if flat is not None else mds.observation_space,
        action_space=mds.action_space,
        metadata=meta,
    )
    try:
        check_dataset(ds)
    except DamagedDataError:
        raise
    except OffbenchError as exc:
        raise DamagedDataError(f"Minari dataset {minari_id} is damaged: {exc}") from None
    return ds


def _damaged(minari_id: str, what: str, exc: BaseException | None = None) -> DamagedDataError:
    why = f" ({type(exc).__name__}: {str(exc)[:160]})" if exc is not None else ""
    return DamagedDataError(
        f"Minari dataset {minari_id} is damaged: {what}{why}; re-create or re-download it "
        f"with Minari (`minari delete {minari_id}` removes it)"
    )


class DictFlattening:
    """How a Dict observation space becomes one flat array (the documented order).

    - Keys in sorted order (Gymnasium's own order for a Dict built from a plain dict).
    - Numeric entries are kept: a Box is flattened (C order), a Discrete is one column
      holding its integer; they are concatenated in key order, so key k occupies columns
      ``offset:offset+size`` (MiniGrid: ``direction`` column 0, ``image`` columns 1-147).
    - Text entries (MiniGrid's ``mission``) are dropped; any other entry is refused.
    - dtype: uint8 when every kept entry fits in uint8 (a uint8 Box, a Discrete with values
      in 0..255), so MiniGrid's image stays uint8 beside its direction; otherwise float32
      (an int64 Discrete next to a float Box is then exact up to 2**24).

    The dataset's metadata records it (``observation_flattening``: kept keys with offsets,
    sizes, shapes and dtypes, dropped keys, the result dtype).
    """

    def __init__(self, space: gym.spaces.Dict, minari_id: str) -> None:
        self.kept: list[dict] = []
        self.dropped: list[str] = []
        lows, highs, offset = [], [], 0
        for key in sorted(space.spaces):
            sub = space.spaces[key]
            if isinstance(sub, gym.spaces.Text):
                self.dropped.append(key)
                continue
            if isinstance(sub, gym.spaces.Box):
                low, high, shape = sub.low.reshape(-1), sub.high.reshape(-1), sub.shape
            elif isinstance(sub, gym.spaces.Discrete):
                low = np.array([sub.start])
                high, shape = low + sub.n - 1, ()
            else:
                raise InvalidInputError(
                    f"Minari dataset {minari_id}: observation key '{key}' is a "
                    f"{type(sub).__name__}; offbench flattens Box and Discrete entries and "
                    "drops Text ones only")
            size = int(np.prod(shape, dtype=np.int64))
            self.kept.append({"key": key, "offset": offset, "size": size, "shape": list(shape),
                              "dtype": str(np.dtype(sub.dtype))})
            lows.append(low.astype(np.float64))
            highs.append(high.astype(np.float64))
            offset += size
        if not self.kept:
            raise InvalidInputError(f"Minari dataset {minari_id}: its Dict observation space "
                                    "holds no numeric entry to learn from")
        low, high = np.concatenate(lows), np.concatenate(highs)
        fits = all(k["dtype"] == "uint8" for k, s in zip(self.kept, self._subs(space),
                                                          strict=True)
                   if isinstance(s, gym.spaces.Box))
        fits = fits and low.min() >= 0 and high.max() <= 255
        self.dtype = np.dtype(np.uint8 if fits else np.float32)
        self.space = gym.spaces.Box(low.astype(self.dtype), high.astype(self.dtype),
                                    (offset,), self.dtype)

    def _subs(self, space: gym.spaces.Dict) -> list:
        return [space.spaces[k["key"]] for k in self.kept]

    def record(self) -> dict:
        return {"order": "sorted keys; Box flattened in C order, Discrete as one column",
                "kept": self.kept, "dropped": self.dropped, "dtype": str(self.dtype)}

    def __call__(self, observations, t: int, bad) -> np.ndarray:
        """One episode's (t+1) Dict observations as a (t+1, D) array."""
        if not isinstance(observations, dict):
            raise bad(f"has observations of type {type(observations).__name__}, not a dict")
        parts = []
        for k in self.kept:
            a = np.asarray(observations.get(k["key"]))
            want = (t + 1, *k["shape"])
            if a.dtype.kind not in "biu" + ("f" if self.dtype.kind == "f" else "") \
                    or a.shape != want:
                raise bad(f"has '{k['key']}' observations of shape {a.shape} and dtype "
                          f"{a.dtype}, expected {want} {k['dtype']}")
            parts.append(a.reshape(t + 1, -1).astype(self.dtype))
        return np.concatenate(parts, axis=1)


def _read_episodes(mds, minari_id: str, flat: DictFlattening | None = None
                   ) -> dict[str, np.ndarray]:
    obs_shape = tuple((flat.space if flat is not None else mds.observation_space).shape)
    cols: dict[str, list] = {k: [] for k in ("obs", "nxt", "act", "rew", "term", "trunc")}
    starts, n = [], 0
    episodes = iter(mds.iterate_episodes())
    for i in itertools.count():
        try:  # only Minari's reading is guarded: a bug of ours keeps its traceback
            ep = next(episodes)
        except StopIteration:
            break
        except _READ_ERRORS as exc:
            raise _damaged(minari_id, f"episode {i} cannot be read", exc) from None
        t = _episode_into(ep, obs_shape, cols,
                          lambda what, i=i: _damaged(minari_id, f"episode {i} {what}"), flat)
        starts.append(n)
        n += t
    if n == 0:
        raise _damaged(minari_id, "it holds no transitions")
    return {
        "observations": np.concatenate(cols["obs"]),
        "next_observations": np.concatenate(cols["nxt"]),
        "actions": np.concatenate(cols["act"]),
        "rewards": np.concatenate(cols["rew"]),
        "terminations": np.concatenate(cols["term"]),
        "truncations": np.concatenate(cols["trunc"]),
        "episode_starts": np.asarray(starts, dtype=np.int64),
    }


def _episode_into(ep, obs_shape: tuple, cols: dict[str, list], bad,
                  flat: DictFlattening | None = None) -> int:
    """Check one episode's arrays and append them to ``cols``; returns its length."""
    act = np.asarray(ep.actions)
    t = len(act)
    if act.dtype.kind not in "iu":
        raise bad(f"has {act.dtype} actions, not integers (a Discrete space's actions)")
    if act.size != t:
        raise bad(f"has actions of shape {act.shape}, expected ({t},)")
    obs = flat(ep.observations, t, bad) if flat is not None else np.asarray(ep.observations)
    if obs.dtype.kind not in "biuf" or obs.shape != (t + 1, *obs_shape):
        raise bad(f"has observations of shape {obs.shape} and dtype {obs.dtype}, expected "
                  f"{(t + 1, *obs_shape)} numbers for {t} actions")
    columns = {}
    for name, kinds in (("rewards", "biuf"), ("terminations", "bu"), ("truncations", "bu")):
        a = np.asarray(getattr(ep, name))
        if a.dtype.kind not in kinds or a.shape != (t,):
            raise bad(f"has {name} of shape {a.shape} and dtype {a.dtype}, expected ({t},) "
                      + ("numbers" if name == "rewards" else "booleans"))
        columns[name] = a
    obs = native(obs)  # a uint8 image stays uint8, floats become float32
    cols["obs"].append(obs[:-1])
    cols["nxt"].append(obs[1:])
    cols["act"].append(act.reshape(t).astype(np.int64))
    cols["rew"].append(columns["rewards"].astype(np.float32))
    cols["term"].append(columns["terminations"].astype(bool))
    cols["trunc"].append(columns["truncations"].astype(bool))
    return t


def _metadata(mds, minari_id: str) -> dict:
    try:
        info = mds.storage.metadata
        spec = mds.spec.env_spec if hasattr(mds, "spec") else None
    except _READ_ERRORS as exc:
        raise _damaged(minari_id, "its metadata cannot be read", exc) from None
    meta = {k: info[k] for k in _MINARI_META if info.get(k) is not None}
    for k in ("ref_min_score", "ref_max_score"):
        if info.get(k) is not None:
            try:
                meta[k] = float(info[k])
            except (TypeError, ValueError):
                raise _damaged(minari_id, f"its {k} {info[k]!r} is not a number") from None
    if spec is not None:
        meta["env_id"] = spec.id
        meta["env_spec"] = spec.to_json()
    pins = _pinned(info.get("requirements"))
    if pins:  # what an offbench export recorded as the env's package versions
        meta["versions"] = pins
    meta["source"] = f"minari:{minari_id}"
    return meta


def _pinned(requirements) -> dict[str, str]:
    """``{name: version}`` of the exact (``name==version``) pins among Minari's requirements."""
    out = {}
    for req in requirements if isinstance(requirements, list) else []:
        name, sep, pin = req.partition("==") if isinstance(req, str) else ("", "", "")
        if sep and name.strip() and pin.strip() and "," not in pin:
            out[name.strip()[:64]] = pin.strip()[:64]
    return out
