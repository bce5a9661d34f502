"""Where a run's files are read from: its folder, or its dataset's archive.

    <runs>/<dataset>/<algo>/seed<k>/<file>    a plain run folder (what training writes)
    <runs>/<dataset>.tar.gz                    the same files, packed (``offbench leaderboard
                                               pack``): members <dataset>/<algo>/seed<k>/<file>
    <runs>/index.json                          each archive's sha256, member and run counts

Runs are data that people share, so nothing here trusts them. An archive is read only
when its sha256 is the one the index records, and only if every member is a regular file
named ``<dataset>/<algo>/seed<k>/<run file>`` (no link, device, absolute or '..' name,
nothing over the size caps): otherwise all its runs are unreadable, with the reason. A
plain run file is opened without following a symlink (``fs.open_regular``) and the walk
never enters a symlinked folder, so what is read lies inside the runs folder. One dataset
may have runs in both layouts (a sweep adds plain folders beside an archive, which
``pack`` then merges); the same run in both is refused, never picked silently.

Archives are written here too (:func:`pack_bytes`), byte for byte a function of their
members: sorted names, fixed mtime, owner and mode, gzip header mtime 0.
"""

from __future__ import annotations

import dataclasses
import gzip
import hashlib
import io
import json
import os
import stat
import tarfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from offbench.errors import DamagedDataError
from offbench.fs import NotRegularFileError, atomic_write, open_regular
from offbench.runs.files import PACKED_FILES, damaged

ARCHIVE_SUFFIX = ".tar.gz"
INDEX = "index.json"
# Caps on untrusted input: a run file, a compressed archive, all of an archive's members.
MAX_FILE_BYTES = 64 << 20
MAX_ARCHIVE_BYTES = 256 << 20
MAX_UNRECORD_FILES_BYTES = 1 << 30
_FOLDER = "folder"  # StoredRun.source of a plain run folder


class Refused(ValueError):
    """A file or archive member that is not read, and why (one phrase)."""


@dataclasses.dataclass(frozen=True)
class IndexEntry:
    """What ``index.json`` records of one archive."""

    sha256: str
    members: int
    runs: int


@dataclasses.dataclass(frozen=True)
class Archive:
    """A dataset's archive as read: its runs' files, or why none of them can be used."""

    name: str
    runs: dict[str, dict[str, bytes]]  # "<dataset>/<algo>/seed<k>" -> file name -> bytes
    problem: str | None = None


@dataclasses.dataclass(frozen=True)
class StoredRun:
    """One run where it is stored: a plain folder, or members of an archive."""

    rel: str  # "<dataset>/<algo>/seed<k>" (an archive-wide problem: the archive's name)
    path: Path  # <runs>/<rel>: where the run is named, a folder or not
    source: str  # "folder" or the archive's file name
    problem: str | None = None  # set: the run is unreadable, and this says why
    members: Mapping[str, bytes] | None = None  # an archived run's files

    def read(self, name: str) -> bytes | None:
        """The bytes of one run file; None when it is missing or not safely readable."""
        if self.members is not None:
            return self.members.get(name)
        try:
            return read_regular(self.path / name)
        except (OSError, Refused):
            return None


def read_regular(path: Path, limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file, never through a final symlink, at most ``limit`` of
    them; :class:`Refused` says why not (``FileNotFoundError`` passes through)."""
    try:
        fd = open_regular(path)
    except NotRegularFileError:
        raise Refused(f"{path.name} is not a regular file") from None
    except OSError:
        if os.path.islink(path):
            raise Refused(f"{path.name} is a symlink (not followed)") from None
        raise
    with os.fdopen(fd, "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise Refused(f"{path.name} is over {limit >> 20} MiB")
    return data


# ---- archives: writing --------------------------------------------------------------

def pack_bytes(members: Mapping[str, bytes]) -> bytes:
    """A tar.gz of ``members`` (name -> bytes) that depends on nothing else: names sorted,
    mtime 0, owner root, mode 0644, PAX format, gzip level 9 with no name and mtime 0."""
    raw = io.BytesIO()
    with tarfile.open(fileobj=raw, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for name in sorted(members):
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(members[name]), 0, 0o644
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            tar.addfile(info, io.BytesIO(members[name]))
    out = io.BytesIO()
    with gzip.GzipFile(filename="", mode="wb", fileobj=out, compresslevel=9, mtime=0) as gz:
        gz.write(raw.getvalue())
    return out.getvalue()


def archive_members(runs: Mapping[str, Mapping[str, bytes]]) -> dict[str, bytes]:
    """Runs' files as archive members, ``<dataset>/<algo>/seed<k>/<file>``."""
    return {f"{rel}/{name}": data for rel, files in runs.items() for name, data in files.items()}


def write_index(root: Path, entries: Mapping[str, IndexEntry]) -> None:
    """``index.json`` with ``entries`` (archive name -> entry), sorted, atomically."""
    doc = {"format": 1, "archives": {name: dataclasses.asdict(entries[name])
                                     for name in sorted(entries)}}
    atomic_write(Path(root) / INDEX, json.dumps(doc, indent=2, sort_keys=True) + "\n")


# ---- archives: reading --------------------------------------------------------------

def read_index(root: Path) -> tuple[dict[str, IndexEntry], str | None]:
    """The index's entries, and why it cannot be used (None: fine, or no index at all)."""
    try:
        doc = json.loads(read_regular(Path(root) / INDEX))
        entries = {str(name): IndexEntry(str(e["sha256"]), int(e["members"]), int(e["runs"]))
                   for name, e in doc["archives"].items()}
    except FileNotFoundError:
        return {}, None
    except (OSError, Refused, ValueError, KeyError, TypeError, AttributeError) as exc:
        why = str(exc) if isinstance(exc, Refused) else type(exc).__name__
        return {}, f"{INDEX} is unreadable ({why})"
    return entries, None


def _member_rel(member: tarfile.TarInfo, stem: str) -> tuple[str, str]:
    """(run, file name) of a member, or :class:`Refused` for anything but a run file."""
    name = member.name
    if not member.isreg():
        kind = "symlink" if member.issym() else "hard link" if member.islnk() else \
            "folder" if member.isdir() else "special file"
        raise Refused(f"member {name!r} is a {kind} (only regular files are read)")
    parts = name.split("/")
    if name.startswith("/") or "\\" in name or any(p in ("", ".", "..") for p in parts):
        raise Refused(f"member {name!r} has an unsafe name")
    if len(parts) != 4 or parts[0] != stem or parts[3] not in PACKED_FILES \
            or any(p.startswith(".") for p in parts):
        raise Refused(f"member {name!r} is not {stem}/<algo>/seed<k>/<run file>")
    if member.size > MAX_FILE_BYTES:
        raise Refused(f"member {name!r} is over {MAX_FILE_BYTES >> 20} MiB")
    return "/".join(parts[:3]), parts[3]


def parse_archive(data: bytes, stem: str) -> dict[str, dict[str, bytes]]:
    """The runs in an archive's bytes; :class:`Refused` on the first unsafe member."""
    runs: dict[str, dict[str, bytes]] = {}
    total = 0
    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
            for member in tar:
                rel, name = _member_rel(member, stem)
                total += member.size
                if total > MAX_UNRECORD_FILES_BYTES:
                    raise Refused(f"members are over {MAX_UNRECORD_FILES_BYTES >> 20} MiB in all")
                if name in runs.get(rel, {}):
                    raise Refused(f"member {member.name!r} appears twice")
                f = tar.extractfile(member)
                runs.setdefault(rel, {})[name] = f.read() if f else b""
    except (tarfile.TarError, OSError, EOFError, zlib.error) as exc:
        raise Refused(f"not a readable tar.gz ({type(exc).__name__})") from None
    return runs


def _load(path: Path, expected: IndexEntry | None, index_problem: str | None) -> Archive:
    stem = path.name.removesuffix(ARCHIVE_SUFFIX)
    try:
        data = read_regular(path, MAX_ARCHIVE_BYTES)
    except (OSError, Refused) as exc:
        return Archive(path.name, {}, f"archive {path.name}: {exc}")
    sha = hashlib.sha256(data).hexdigest()
    try:
        runs = parse_archive(data, stem)
    except Refused as exc:
        return Archive(path.name, {}, f"archive {path.name} is unsafe: {exc}")
    problem = None
    if index_problem or expected is None:
        problem = index_problem or f"not listed in {INDEX}"
    elif sha != expected.sha256:
        problem = f"sha256 {sha[:12]} differs from {INDEX}'s {expected.sha256[:12]}"
    elif sum(map(len, runs.values())) != expected.members:
        problem = f"{sum(map(len, runs.values()))} members, {INDEX} says {expected.members}"
    if problem:
        return Archive(path.name, runs, f"archive {path.name} is not the packed one: {problem}")
    return Archive(path.name, runs)


_CACHE: dict[tuple, Archive] = {}
_CACHE_SIZE = 64  # archives kept parsed (a sweep's plan asks each one once per seed)


def load_archive(path: Path) -> Archive:
    """A dataset's archive, read and checked against its runs folder's index (cached
    while the file and the index are unchanged)."""
    path = Path(path)
    entries, index_problem = read_index(path.parent)
    try:
        st = os.stat(path, follow_symlinks=False)
        key = (str(path.resolve()), st.st_ino, st.st_mtime_ns, st.st_size,
               entries.get(path.name), index_problem)
    except OSError:
        key = None
    if key is not None and key in _CACHE:
        return _CACHE[key]
    archive = _load(path, entries.get(path.name), index_problem)
    if key is not None:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = archive
    return archive


def archive_paths(root: Path) -> list[Path]:
    """The archives in a runs folder (temp files are hidden, so never listed)."""
    try:
        names = sorted(e.name for e in os.scandir(root))
    except OSError:
        return []
    return [Path(root) / n for n in names
            if n.endswith(ARCHIVE_SUFFIX) and not n.startswith(".")]


# ---- plain folders ------------------------------------------------------------------

def _subfolders(folder: Path, rel: str) -> tuple[list[tuple[str, Path]], list[StoredRun]]:
    """(name, path) of the visible real folders in ``folder``, and a refused entry for
    each symlinked one (never entered: it may lead out of the runs folder)."""
    found, refused = [], []
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError:
        return [], []
    for e in entries:
        if e.name.startswith("."):
            continue  # temp folders and locks
        sub = f"{rel}/{e.name}" if rel else e.name
        if e.is_symlink():
            if e.is_dir():
                refused.append(StoredRun(sub, Path(e.path), _FOLDER,
                                         "a symlinked folder (not followed)"))
        elif e.is_dir(follow_symlinks=False):
            found.append((sub, Path(e.path)))
    return found, refused


def _unsafe_file(run_dir: Path) -> str | None:
    """Why a run folder's files cannot be read as they are, or None."""
    for name in PACKED_FILES:
        try:
            mode = os.lstat(run_dir / name).st_mode
        except OSError:
            continue
        if stat.S_ISLNK(mode):
            return f"{name} is a symlink (not followed: a run's files must be its own)"
        if not stat.S_ISREG(mode):
            return f"{name} is not a regular file"
    return None


def folder_runs(root: Path) -> list[StoredRun]:
    """``<root>/<dataset>/<algo>/seed<k>/`` folders (hidden ones skipped, symlinked ones
    refused), each with the reason it cannot be read, if any."""
    out: list[StoredRun] = []
    level = [("", Path(root))]
    for _ in range(3):
        deeper = []
        for rel, folder in level:
            found, refused = _subfolders(folder, rel)
            deeper += found
            out += refused
        level = deeper
    out += [StoredRun(rel, path, _FOLDER, _unsafe_file(path)) for rel, path in level]
    return out


# ---- both ---------------------------------------------------------------------------

def archived_runs(root: Path) -> list[StoredRun]:
    """Every run in the archives of ``root``; an archive that cannot be used gives each
    run it names (or, naming none, itself) with the reason."""
    out = []
    for path in archive_paths(root):
        archive = load_archive(path)
        if not archive.runs:
            out.append(StoredRun(path.name, Path(root) / path.name, path.name,
                                 archive.problem or f"archive {path.name} holds no runs"))
        for rel, files in sorted(archive.runs.items()):
            out.append(StoredRun(rel, Path(root) / rel, path.name, archive.problem,
                                 None if archive.problem else files))
    return out


def stored_runs(root: str | Path) -> list[StoredRun]:
    """Every run under a runs folder, plain and archived, sorted by name. A run both in
    an archive and in a folder is refused in both places (one line each)."""
    root = Path(root)
    plain, packed = folder_runs(root), archived_runs(root)
    where = {s.rel: s.source for s in packed}
    both = {s.rel for s in plain} & set(where)
    out = []
    for s in plain + packed:
        if s.rel in both:
            s = dataclasses.replace(s, members=None, problem=(
                f"{s.rel} is both in {where[s.rel]} and a folder; delete one of them "
                "(offbench leaderboard pack merges only new runs)"))
        out.append(s)
    return sorted(out, key=lambda s: (s.rel, s.source))


def _archived(run_dir: Path) -> tuple[Path, str] | None:
    """(archive, member run) where a run folder's runs folder would pack it."""
    parts = Path(run_dir).parts
    if len(parts) < 4:
        return None
    root = Path(run_dir).parents[2]
    return root / f"{parts[-3]}{ARCHIVE_SUFFIX}", "/".join(parts[-3:])


def _archived_files(run_dir: Path) -> Mapping[str, bytes]:
    """The files a run has in its dataset's archive ({} without an archive); one line
    when the archive cannot be trusted (so nothing is retrained over it)."""
    found = _archived(run_dir)
    if found is None or not os.path.lexists(found[0]):
        return {}
    archive = load_archive(found[0])
    if archive.problem:
        raise DamagedDataError(
            f"{archive.problem}; restore it (`git checkout {found[0]}`), or delete it and "
            f"its entry in {INDEX} to train its runs again")
    return archive.runs.get(found[1], {})


def has_file(run_dir: str | Path, name: str) -> bool:
    """Whether a run has ``name``: in its folder, or in its dataset's archive."""
    return (Path(run_dir) / name).exists() or name in _archived_files(Path(run_dir))


def run_file(run_dir: str | Path, name: str) -> bytes | None:
    """One run file's bytes: the plain file (never through a symlink), else the member of
    its dataset's archive; None when neither has it."""
    path = Path(run_dir) / name
    try:
        return read_regular(path)
    except FileNotFoundError:
        return _archived_files(Path(run_dir)).get(name)
    except (OSError, Refused) as exc:
        raise damaged(path, str(exc)) from None


def run_json(run_dir: str | Path, name: str) -> Any:
    """A run's JSON file, parsed; one line (damaged) when it is missing or not JSON."""
    data = run_file(run_dir, name)
    try:
        if data is None:
            raise FileNotFoundError(name)
        return json.loads(data)
    except (OSError, ValueError) as exc:
        raise damaged(Path(run_dir) / name, f"unreadable JSON ({type(exc).__name__})") from None
