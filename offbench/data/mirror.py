"""Mirrors: a directory layout any static file server can host, and ``download`` from one.

Layout of a mirror root (the bundled ``datasets/`` folder is one)::

    index.json                                   {"datasets": {id: {"files": {...}, "metadata": {...}}}}
    <namespace>/<name>-vN/data.h5                the store's own files, byte for byte
    <namespace>/<name>-vN/manifest.json

``download`` fetches every file of an id into ``$OFFBENCH_HOME/downloads/`` as ``.part`` files
(resumed with an HTTP Range request, or a seek for local mirrors, when a previous try was cut
off), checks size and sha256 against the mirror's index and, for standard ids, against the
bundled catalog, and only then installs the folder with the store's atomic rename (which runs
the store's content checker). Any failure raises ``OffbenchError`` and leaves the store exactly
as it was.

A mirror is untrusted: its index is validated entry by entry, every path it names must stay
inside the mirror and the store, no file is read past its declared size, declared sizes are
capped (``OFFBENCH_MAX_DOWNLOAD_BYTES``), and a local mirror may only hold regular files.
"""

from __future__ import annotations

import errno
import http.client
import json
import os
import re
import shutil
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

from filelock import FileLock

from offbench import fs
from offbench.data import store
from offbench.data.catalog import bundled_mirror, load_catalog
from offbench.data.ids import NotInstalledError, join_under, parse_id, relative_path
from offbench.errors import (
    DamagedDataError,
    InvalidInputError,
    OffbenchError,
    UnknownIdError,
    did_you_mean,
)

__all__ = ["FILES", "INDEX", "bundled_mirror", "check_entry", "default_remote", "download",
           "fetch_index", "max_download_bytes", "publish", "read_index"]

INDEX = "index.json"
FILES = (store.DATA_FILE, store.MANIFEST)
TIMEOUT_S = 30
MAX_DOWNLOAD_BYTES = 8 << 30  # per file, unless OFFBENCH_MAX_DOWNLOAD_BYTES says otherwise
MAX_INDEX_BYTES = 64 << 20
PUBLISH_LOCK = ".offbench-publish.lock"
_CHUNK = 1 << 16
_SHA256 = re.compile(r"[0-9a-fA-F]{64}")

Progress = Callable[[int, int], None]  # (bytes done, bytes total) of the whole dataset


def default_remote() -> str:
    """``$OFFBENCH_REMOTE`` if set, else the bundled mirror."""
    return os.environ.get("OFFBENCH_REMOTE") or str(bundled_mirror())


def max_download_bytes() -> int:
    """The largest file size a mirror may declare (``$OFFBENCH_MAX_DOWNLOAD_BYTES``, 8 GiB)."""
    raw = os.environ.get("OFFBENCH_MAX_DOWNLOAD_BYTES")
    if not raw:
        return MAX_DOWNLOAD_BYTES
    try:
        value = int(raw)
    except ValueError:
        value = 0
    if value <= 0:
        raise InvalidInputError(
            f"OFFBENCH_MAX_DOWNLOAD_BYTES={raw!r} is not a positive number of bytes; "
            "set it to e.g. 20000000000 or unset it for the 8 GiB default"
        )
    return value


def _split(remote: str) -> urllib.parse.SplitResult:
    try:
        return urllib.parse.urlsplit(remote)
    except ValueError as exc:
        raise InvalidInputError(f"mirror {_short(remote)} is not a valid URL ({exc}); use "
                                "http://HOST/PATH, file:///PATH or a directory path") from None


def _is_http(remote: str) -> bool:
    return _split(remote).scheme in ("http", "https")


def _local_root(remote: str) -> Path:
    parts = _split(remote)
    if parts.scheme == "file":
        return Path(urllib.request.url2pathname(parts.path))
    if parts.scheme and len(parts.scheme) > 1:  # one letter is a Windows drive
        raise InvalidInputError(
            f"mirror '{remote}' has an unsupported scheme '{parts.scheme}'; "
            "use http://, https://, file:// or a directory path"
        )
    return Path(remote).expanduser()


def _url(remote: str, rel: str) -> str:
    return remote.rstrip("/") + "/" + urllib.parse.quote(rel)


def _safe_rel(rel: Any) -> bool:
    """Whether ``rel`` is a relative POSIX path that cannot leave the folder it is joined to."""
    if not isinstance(rel, str) or not rel or "\\" in rel or "\0" in rel:
        return False
    parts = rel.split("/")
    return not rel.startswith("/") and all(p not in ("", ".", "..") for p in parts)


# ---- reading a mirror ----------------------------------------------------------------


def fetch_index(remote: str | None = None) -> dict[str, Any]:
    """The mirror's ``index.json`` with every entry checked; a broken mirror is one line."""
    remote = remote or default_remote()
    index = read_index(remote)
    for did, entry in index["datasets"].items():
        check_entry(remote, did, entry)
    return index


def read_index(remote: str) -> dict[str, Any]:
    """The index's top level (a ``datasets`` table), entries unchecked."""
    try:
        if _is_http(remote):
            with _urlopen(remote, _url(remote, INDEX)) as resp:
                raw = resp.read(MAX_INDEX_BYTES + 1)
        else:
            path = _local_root(remote) / INDEX
            if not os.path.lexists(path):
                raise OffbenchError(
                    f"mirror '{remote}' has no {INDEX}; point --remote (or OFFBENCH_REMOTE) "
                    "at a folder written by `offbench datasets publish`"
                )
            with _open_regular(path, remote) as f:
                raw = f.read(MAX_INDEX_BYTES + 1)
    except (OSError, http.client.HTTPException) as exc:
        raise OffbenchError(f"cannot read {INDEX} of mirror '{remote}': {_why(exc)}") from None
    if len(raw) > MAX_INDEX_BYTES:
        raise DamagedDataError(
            f"{INDEX} of mirror '{remote}' is over {MAX_INDEX_BYTES >> 20} MiB; "
            "that is not an offbench mirror index: check the mirror URL"
        )
    try:
        index = json.loads(raw)
    except (ValueError, RecursionError):
        raise DamagedDataError(
            f"{INDEX} of mirror '{remote}' is not valid JSON; the mirror is damaged: "
            "republish it or use another mirror"
        ) from None
    if not isinstance(index, dict) or not isinstance(index.get("datasets"), dict):
        raise DamagedDataError(
            f"{INDEX} of mirror '{remote}' has no 'datasets' table; the mirror is damaged: "
            "republish it or use another mirror"
        )
    return index


def check_entry(remote: str, did: Any, entry: Any) -> dict[str, Any]:
    """Validate one index entry; returns ``{"files": {name: {sha256, size, path}}, "metadata"}``
    with sizes as ints and sha256s lower-case. A malformed entry is one line naming it."""

    def bad(why: str) -> DamagedDataError:
        return DamagedDataError(
            f"mirror '{remote}' lists {_short(did)} with {why}; its {INDEX} is damaged: "
            "republish the mirror or use another one"
        )

    try:
        canonical = str(parse_id(did))
    except OffbenchError:
        canonical = None
    if canonical != did:
        raise bad("a name that is not a dataset id (namespace/name-vN)")
    if not isinstance(entry, dict) or not isinstance(entry.get("files"), dict):
        raise bad("no 'files' table")
    if not isinstance(entry.get("metadata", {}), dict):
        raise bad("'metadata' that is not a table")
    files = entry["files"]
    for name in files:
        if not _safe_rel(name) or "/" in name:
            raise bad(f"a file name {_short(name)} that is not a plain file name")
    out = {}
    for name in FILES:
        if name not in files:
            raise bad(f"no {name}")
        out[name] = _check_file_info(files[name], name, did, bad)
    return {"files": out, "metadata": entry.get("metadata", {})}


def _short(value: Any) -> str:
    """``repr`` cut to a readable length: a hostile index must not flood the terminal."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _check_file_info(info: Any, name: str, did: str, bad) -> dict[str, Any]:
    if not isinstance(info, dict):
        raise bad(f"a {name} entry that is not a table")
    size, sha, rel = info.get("size"), info.get("sha256"), info.get("path")
    if isinstance(size, bool) or not isinstance(size, int) or not 0 <= size <= store.MAX_FILE_BYTES:
        raise bad(f"a {name} size of {_short(size)} (expected a whole number of bytes, 0 to "
                  f"{store.MAX_FILE_BYTES:,})")
    if not isinstance(sha, str) or not _SHA256.fullmatch(sha):
        raise bad(f"a {name} sha256 of {_short(sha)} (expected 64 hex digits)")
    if rel is None:
        rel = f"{relative_path(did)}/{name}"
    elif not _safe_rel(rel):
        raise bad(f"a {name} path of {_short(rel)} that leaves the mirror")
    return {"size": size, "sha256": sha.lower(), "path": rel}


def _urlopen(remote: str, url: str, offset: int = 0):
    """Open ``url``; with an ``offset``, a 416 (nothing past it) returns ``None``."""
    req = urllib.request.Request(url, headers={"User-Agent": "offbench"})
    if offset:
        req.add_header("Range", f"bytes={offset}-")
    try:
        return urllib.request.urlopen(req, timeout=TIMEOUT_S)
    except urllib.error.HTTPError as exc:
        exc.close()
        if exc.code == 416 and offset:
            return None
        if exc.code == 404:
            raise OffbenchError(
                f"{url} was not found on mirror '{remote}' (HTTP 404); check the mirror URL "
                "and what it offers with `offbench datasets list --remote URL`"
            ) from None
        raise OffbenchError(f"mirror '{remote}' answered HTTP {exc.code} for {url}") from None
    except (urllib.error.URLError, OSError, http.client.HTTPException, ValueError) as exc:
        raise OffbenchError(
            f"cannot reach mirror '{remote}' ({_why(exc)}); check the URL or your network, "
            "or use the bundled mirror (no --remote)"
        ) from None


def _open_regular(path: Path, remote: str):
    """Open a local mirror's file for reading; anything but a regular file inside the mirror
    (a symlink, FIFO, device) is refused without blocking on it."""
    root = os.path.realpath(_local_root(remote))
    try:
        fd = fs.open_regular(path)
    except FileNotFoundError:
        raise OffbenchError(f"{path} is missing from mirror '{remote}'; republish the mirror") \
            from None
    except fs.NotRegularFileError:
        fd = None
    except OSError as exc:
        if exc.errno != errno.ELOOP:
            raise OffbenchError(
                f"cannot read {path} of mirror '{remote}' ({exc.strerror}); fix its "
                "permissions or use another mirror"
            ) from None
        fd = None
    inside = os.path.realpath(path).startswith(root.rstrip(os.sep) + os.sep)
    if fd is None or not inside:
        if fd is not None:
            os.close(fd)
        raise DamagedDataError(
            f"{path} in mirror '{remote}' is not a regular file inside the mirror (a link, "
            "device or pipe); refusing it: republish the mirror with real files"
        )
    return os.fdopen(fd, "rb")


def _why(exc: BaseException) -> str:
    reason = getattr(exc, "reason", None) or getattr(exc, "strerror", None) or exc
    return str(reason)


# ---- download -------------------------------------------------------------------------


def download(
    dataset_id: str, remote: str | None = None, progress: Progress | None = None
) -> Path:
    """Fetch, verify and atomically install ``dataset_id``; returns its store folder.

    Already installed and intact with the same files: nothing is fetched. A cut-off transfer
    keeps its ``.part`` files, so running the same download again resumes it.
    """
    did = str(parse_id(dataset_id))
    rel = relative_path(did)
    remote = remote or default_remote()
    offered = read_index(remote)["datasets"]
    if did not in offered:
        raise UnknownIdError(
            f"mirror '{remote}' does not offer '{did}'.{did_you_mean(did, offered)} "
            "`offbench datasets list --remote URL` shows what it has"
        )
    files = check_entry(remote, did, offered[did])["files"]
    limit = max_download_bytes()
    for name in FILES:
        if files[name]["size"] > limit:
            raise InvalidInputError(
                f"mirror '{remote}' declares {name} of {did} as {files[name]['size']:,} bytes, "
                f"over the download limit of {limit:,}; set OFFBENCH_MAX_DOWNLOAD_BYTES "
                "higher if you trust this mirror"
            )
    expected = _expected_hashes(did, files)
    store.check_writable()  # an unusable home is one clear line before the first byte
    lock_dir = fs.make_dirs(store.offbench_home() / "downloads")
    # Two downloads of one id must not write the same .part files at once.
    with FileLock(str(lock_dir / (rel.replace("/", "__") + ".lock"))):
        return _download_locked(did, remote, files, expected, progress)


def _download_locked(did: str, remote: str, files: dict, expected: dict[str, str],
                     progress: Progress | None) -> Path:
    if store.is_installed(did):
        return _installed_copy(did, expected)
    parts = fs.make_dirs(join_under(store.offbench_home() / "downloads", did))
    try:
        _check_free_space(did, parts, files)
        _fetch_all(did, remote, files, expected, parts, progress)
        _check_manifest(did, remote, parts, expected)
        final = _install(did, parts)
    except OSError as exc:
        fix = ("free some space" if exc.errno in (errno.ENOSPC, errno.EDQUOT)
               else "fix OFFBENCH_HOME")
        raise OffbenchError(
            f"disk error while downloading {did} ({_why(exc)}); the store was left as it was: "
            f"{fix} and run the download again"
        ) from None
    shutil.rmtree(parts, ignore_errors=True)
    return final


def _installed_copy(did: str, expected: dict[str, str]) -> Path:
    problems = store.verify(did)
    if problems:
        raise DamagedDataError(
            f"{did} is installed but damaged ({'; '.join(problems)}); delete it with "
            f"`offbench datasets delete {did}` and download it again"
        )
    manifest = store.read_manifest(store.dataset_dir(did)) or {}
    mine = manifest.get("files", {}).get(store.DATA_FILE, {}).get("sha256")
    if mine == expected[store.DATA_FILE]:
        return store.dataset_dir(did)
    raise OffbenchError(
        f"{did} is already installed with different data and versions are immutable; "
        f"`offbench datasets delete {did}` first if you want the mirror's copy"
    )


def _check_free_space(did: str, parts: Path, files: dict) -> None:
    """Refuse before the first byte if what is left to fetch cannot fit."""
    needed = 0
    for name in FILES:
        part = parts / f"{name}.part"
        have = part.stat().st_size if part.exists() else 0
        needed += max(0, files[name]["size"] - have)
    free = shutil.disk_usage(parts).free
    if needed > free:
        raise OffbenchError(
            f"not enough disk space to download {did}: it needs {needed:,} more bytes and "
            f"{parts} has {free:,} free; free some space or point OFFBENCH_HOME at a bigger disk"
        )


def _fetch_all(did: str, remote: str, files: dict, expected: dict[str, str], parts: Path,
               progress: Progress | None) -> None:
    total = sum(files[n]["size"] for n in FILES)
    done = 0
    for name in FILES:
        info = files[name]
        part = parts / f"{name}.part"
        base = done
        _fetch(remote, info["path"], part, info["size"],
               (lambda n, b=base: progress(b + n, total)) if progress else None)
        done += info["size"]
        digest = store.sha256_file(part)
        if digest != expected[name]:
            got = part.stat().st_size
            part.unlink()  # a bad copy is never resumed from
            sizes = "" if got == info["size"] else f", {got:,} of {info['size']:,} bytes"
            raise DamagedDataError(
                f"{name} of {did} from mirror '{remote}' failed its sha256 check "
                f"(got {digest[:12]}…, expected {expected[name][:12]}…{sizes}); nothing was "
                "installed, and the damaged download was deleted: try again or another mirror"
            )


def _check_manifest(did: str, remote: str, parts: Path, expected: dict[str, str]) -> None:
    try:
        manifest = json.loads((parts / f"{store.MANIFEST}.part").read_text())
        data_sha = manifest["files"][store.DATA_FILE]["sha256"]
        ok = manifest["id"] == did and data_sha == expected[store.DATA_FILE]
    except (ValueError, KeyError, TypeError, RecursionError):
        ok = False
    if not ok:
        raise DamagedDataError(
            f"the manifest of {did} on mirror '{remote}' does not describe its data.h5; "
            "the mirror is inconsistent: republish it"
        )


def _install(did: str, parts: Path) -> Path:
    """Move the verified parts into a staging folder and install it (the store's checker
    looks at the content there); a refused install deletes them."""
    with store.staging_dir() as staged:
        for name in FILES:
            _move(parts / f"{name}.part", staged / name)
            fs.finish_file(staged / name)
        return store.install_dir(did, staged)


def _move(src: Path, dst: Path) -> None:
    try:
        os.replace(src, dst)
    except OSError as exc:
        if exc.errno != errno.EXDEV:  # downloads/ and the store on different disks
            raise
        shutil.copyfile(src, dst)
        src.unlink()


def _expected_hashes(did: str, files: dict[str, Any]) -> dict[str, str]:
    """The mirror's sha256s; a standard id must also match the bundled catalog, so a mirror
    cannot serve different bytes under a standard name."""
    expected = {n: files[n]["sha256"] for n in FILES}
    std = load_catalog().get(did)
    if std:
        listed = {**std.get("files", {}), store.MANIFEST: std.get("manifest", {})}
        for name, info in listed.items():
            if name in expected and info.get("sha256") != expected[name]:
                raise DamagedDataError(
                    f"mirror lists {did} with a {name} whose sha256 differs from offbench's "
                    "standard catalog; refusing it: use a mirror of the official datasets"
                )
    return expected


def _fetch(remote: str, rel: str, part: Path, size: int, progress: Progress | None) -> None:
    """Bring ``part`` to ``size`` bytes of the mirror's ``rel``, resuming what is there.

    Returns early, short, only when the mirror has no more bytes to give (a local file's
    end, a complete HTTP body, HTTP 416): the caller's sha256 check then decides.
    """
    have = part.stat().st_size if part.exists() else 0
    if have > size:  # not a prefix of this file: start over
        part.unlink()
        have = 0
    if have == size:
        return
    fetch = _fetch_http if _is_http(remote) else _fetch_local
    complete = fetch(remote, rel, part, have, size, progress)
    got = part.stat().st_size if part.exists() else 0
    if got < size and not complete:
        raise OffbenchError(
            f"the transfer of {rel} from mirror '{remote}' stopped at {got:,} of {size:,} bytes "
            "(connection dropped); nothing was installed: run the same download again to resume"
        )


def _fetch_http(remote: str, rel: str, part: Path, have: int, size: int,
                progress: Progress | None) -> bool:
    url = _url(remote, rel)
    resp = _urlopen(remote, url, offset=have)
    if resp is None:  # 416: the server has nothing past what we hold
        return True
    with resp:
        if have and resp.status != 206:  # the server ignored Range: take it from the top
            have = 0
        length = resp.headers.get("Content-Length")
        length = int(length) if length and length.isdigit() else None
        if length is not None and have + length > size:
            _too_long(part, url, remote, size)
        done, clean = _copy_stream(resp, part, have, size, progress, url, remote)
    # Complete only when the whole declared body arrived: a short read without error is
    # how urllib reports a dropped connection, and that .part is kept to resume.
    return clean and length is not None and done - have == length


def _fetch_local(remote: str, rel: str, part: Path, have: int, size: int,
                 progress: Progress | None) -> bool:
    src = _local_root(remote) / rel
    with _open_regular(src, remote) as f:
        f.seek(have)
        return _copy_stream(f, part, have, size, progress, str(src), remote)[1]


def _too_long(part: Path, where: str, remote: str, size: int) -> None:
    part.unlink(missing_ok=True)
    raise DamagedDataError(
        f"{where} on mirror '{remote}' is longer than the {size:,} bytes its index declares; "
        "the mirror is damaged, nothing was installed: republish it or use another mirror"
    )


def _copy_stream(src, part: Path, have: int, size: int, progress: Progress | None,
                 where: str, remote: str) -> tuple[int, bool]:
    """Append ``src`` to ``part`` up to ``size`` bytes; returns the bytes ``part`` now holds
    and whether ``src`` ended without an error.

    A dropped source just ends early; a failing disk raises ``OSError``; a source with bytes
    beyond ``size`` is a damaged mirror.
    """
    with open(part, "r+b" if have else "wb") as out:
        out.seek(have)
        out.truncate()
        done = have
        try:
            while done < size:
                block = src.read(min(_CHUNK, size - done))
                if not block:
                    return done, True
                out.write(block)
                done += len(block)
                if progress:
                    progress(done)
            extra = src.read(1)
        except (OSError, http.client.HTTPException):
            return done, False  # connection reset or incomplete read: keep what arrived
    if extra:
        _too_long(part, where, remote, size)
    return done, True


# ---- publish --------------------------------------------------------------------------


def publish(dataset_ids: list[str], to: str | Path) -> Path:
    """Write installed datasets into the mirror at ``to`` and update its ``index.json``.

    A published id is immutable there too: different content under an id the mirror
    already lists is refused. Files appear by atomic rename, the index last, and the whole
    update holds a lock on the mirror so concurrent publishers never lose each other's
    entries. Modes follow the umask (0644/0755 under 022), so any static server can serve it.
    """
    root = Path(to).expanduser()
    ids = list(dict.fromkeys(str(parse_id(d)) for d in dataset_ids))
    for did in ids:
        if not store.exists(did):
            fix = (f" `offbench download {did}` installs it" if did in load_catalog()
                   else did_you_mean(did, store.installed_ids()))
            raise NotInstalledError(f"{did} is not installed, so it cannot be published.{fix}")
        problems = store.verify(did)
        if problems:
            raise DamagedDataError(
                f"{did} is damaged ({'; '.join(problems)}); it was not published"
            )
    try:
        fs.make_dirs(root)
        with FileLock(str(root / PUBLISH_LOCK)):
            # Only the folders publish writes in: --to may be any folder, even a home.
            fs.remove_stale_temps(root)
            if (root / INDEX).exists():
                index = fetch_index(root.absolute().as_uri())
            else:
                index = {"format": "offbench-mirror/1", "datasets": {}}
            for did in ids:
                index["datasets"][did] = _publish_one(did, root, index["datasets"].get(did))
            fs.atomic_write(root / INDEX, json.dumps(index, indent=2, sort_keys=True) + "\n")
    except OSError as exc:
        raise OffbenchError(
            f"cannot write the mirror at {root}: {_why(exc)}; pass a writable folder to --to"
        ) from None
    return root


def _publish_one(did: str, root: Path, listed: dict | None) -> dict[str, Any]:
    src = store.dataset_dir(did)
    manifest = store.read_manifest(src)
    rel = relative_path(did)
    files = {}
    for name in FILES:
        f = src / name
        files[name] = {"sha256": store.sha256_file(f), "size": f.stat().st_size,
                       "path": f"{rel}/{name}"}
    if listed is not None:
        old = listed.get("files", {}).get(store.DATA_FILE, {}).get("sha256")
        if old != files[store.DATA_FILE]["sha256"]:
            raise OffbenchError(
                f"the mirror at {root} already lists {did} with different data; versions are "
                f"immutable: publish it under {store.next_free_version(did)} instead"
            )
    dest = fs.make_dirs(join_under(root, did))
    fs.remove_stale_temps(dest)
    for name in FILES:
        with open(src / name, "rb") as f_in:
            fs.atomic_write(dest / name, lambda out, f_in=f_in: shutil.copyfileobj(f_in, out))
    return {"files": files, "metadata": manifest["metadata"]}
