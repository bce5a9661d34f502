"""Mirrors: a directory layout any static file server can host, and ``download`` from one.

Layout of a mirror root (the bundled ``datasets/`` folder is one)::

    index.json                                   {"datasets": {id: {"files": {...}, "metadata": {...}}}}
    <namespace>/<name>-vN/data.h5                the store's own files, byte for byte
    <namespace>/<name>-vN/manifest.json

``download`` fetches every file of an id into ``$OFFBENCH_HOME/downloads/`` as ``.part`` files
(resumed with an HTTP Range request, or a seek for local mirrors, when a previous try was cut
off), checks size and sha256 against the mirror's index and, for standard ids, against the
bundled catalog, and only then installs the folder with the store's atomic rename. Any failure
raises ``OffbenchError`` and leaves the store exactly as it was.
"""

from __future__ import annotations

import http.client
import json
import os
import shutil
import tempfile
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

from filelock import FileLock

from offbench.data import store
from offbench.data.ids import parse_id
from offbench.errors import OffbenchError, did_you_mean

INDEX = "index.json"
FILES = (store.DATA_FILE, store.MANIFEST)
TIMEOUT_S = 30
_CHUNK = 1 << 16

Progress = Callable[[int, int], None]  # (bytes done, bytes total) of the whole dataset


def bundled_mirror() -> Path:
    """The ``datasets/`` folder at the repository root (a mirror of the standard datasets)."""
    import offbench

    return Path(offbench.__file__).resolve().parent.parent / "datasets"


def default_remote() -> str:
    """``$OFFBENCH_REMOTE`` if set, else the bundled mirror."""
    return os.environ.get("OFFBENCH_REMOTE") or str(bundled_mirror())


def _is_http(remote: str) -> bool:
    return urllib.parse.urlsplit(remote).scheme in ("http", "https")


def _local_root(remote: str) -> Path:
    parts = urllib.parse.urlsplit(remote)
    if parts.scheme == "file":
        return Path(urllib.request.url2pathname(parts.path))
    if parts.scheme and len(parts.scheme) > 1:  # one letter is a Windows drive
        raise OffbenchError(
            f"mirror '{remote}' has an unsupported scheme '{parts.scheme}'; "
            "use http://, https://, file:// or a directory path"
        )
    return Path(remote).expanduser()


def _url(remote: str, rel: str) -> str:
    return remote.rstrip("/") + "/" + urllib.parse.quote(rel)


def _rel_dir(dataset_id: str) -> str:
    return str(store.dataset_dir(dataset_id).relative_to(store.datasets_root()).as_posix())


# ---- reading a mirror ----------------------------------------------------------------


def fetch_index(remote: str | None = None) -> dict[str, Any]:
    """The mirror's ``index.json`` as a dict; an unreachable or broken mirror is one line."""
    remote = remote or default_remote()
    try:
        if _is_http(remote):
            with _urlopen(remote, _url(remote, INDEX)) as resp:
                raw = resp.read()
        else:
            path = _local_root(remote) / INDEX
            if not path.exists():
                raise OffbenchError(
                    f"mirror '{remote}' has no {INDEX}; point --remote (or OFFBENCH_REMOTE) "
                    "at a folder written by `offbench datasets publish`"
                )
            raw = path.read_bytes()
        index = json.loads(raw)
    except OffbenchError:
        raise
    except (OSError, ValueError) as exc:
        raise OffbenchError(f"cannot read {INDEX} of mirror '{remote}': {_why(exc)}") from None
    if not isinstance(index, dict) or not isinstance(index.get("datasets"), dict):
        raise OffbenchError(f"{INDEX} of mirror '{remote}' has no 'datasets' table")
    return index


def _urlopen(remote: str, url: str, offset: int = 0):
    req = urllib.request.Request(url, headers={"User-Agent": "offbench"})
    if offset:
        req.add_header("Range", f"bytes={offset}-")
    try:
        return urllib.request.urlopen(req, timeout=TIMEOUT_S)
    except urllib.error.HTTPError as exc:
        if exc.code == 404:
            raise OffbenchError(
                f"{url} was not found on mirror '{remote}' (HTTP 404); check the mirror URL "
                "and what it offers with `offbench datasets list --remote URL`"
            ) from None
        raise OffbenchError(f"mirror '{remote}' answered HTTP {exc.code} for {url}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise OffbenchError(
            f"cannot reach mirror '{remote}' ({_why(exc)}); check the URL or your network, "
            "or use the bundled mirror (no --remote)"
        ) from None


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
    remote = remote or default_remote()
    index = fetch_index(remote)
    offered = index["datasets"]
    if did not in offered:
        raise OffbenchError(
            f"mirror '{remote}' does not offer '{did}'.{did_you_mean(did, offered)} "
            "`offbench datasets list --remote URL` shows what it has"
        )
    files = offered[did].get("files", {})
    missing = [n for n in FILES if n not in files]
    if missing:
        raise OffbenchError(f"mirror '{remote}' lists {did} without {', '.join(missing)}")
    expected = _expected_hashes(did, files)
    lock_dir = store.offbench_home() / "downloads"
    lock_dir.mkdir(parents=True, exist_ok=True)
    # Two downloads of one id must not write the same .part files at once.
    with FileLock(str(lock_dir / (_rel_dir(did).replace("/", "__") + ".lock"))):
        return _download_locked(did, remote, files, expected, progress)


def _download_locked(did: str, remote: str, files: dict, expected: dict[str, str],
                     progress: Progress | None) -> Path:
    if store.is_installed(did):
        problems = store.verify(did)
        if problems:
            raise OffbenchError(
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

    total = sum(int(files[n]["size"]) for n in FILES)
    done = 0
    try:
        parts = _download_dir(did)
        for name in FILES:
            info = files[name]
            rel = info.get("path") or f"{_rel_dir(did)}/{name}"
            part = parts / f"{name}.part"
            base = done
            _fetch(remote, rel, part, int(info["size"]),
                   (lambda n, b=base: progress(b + n, total)) if progress else None)
            done += int(info["size"])
            digest = store.sha256_file(part)
            if digest != expected[name]:
                part.unlink()  # a bad copy is never resumed from
                raise OffbenchError(
                    f"{name} of {did} from mirror '{remote}' failed its sha256 check "
                    f"(got {digest[:12]}…, expected {expected[name][:12]}…); nothing was "
                    "installed, and the damaged download was deleted: try again or another mirror"
                )
        try:
            manifest = json.loads((parts / f"{store.MANIFEST}.part").read_text())
            data_info = manifest["files"][store.DATA_FILE]
        except (ValueError, KeyError, TypeError):
            manifest, data_info = {}, {}
        if manifest.get("id") != did or data_info.get("sha256") != expected[store.DATA_FILE]:
            raise OffbenchError(
                f"the manifest of {did} on mirror '{remote}' does not describe its data.h5; "
                "the mirror is inconsistent: republish it"
            )
        with store.staging_dir() as staged:
            for name in FILES:
                shutil.copyfile(parts / f"{name}.part", staged / name)
            final = store.install_dir(did, staged)
    except OSError as exc:
        raise OffbenchError(
            f"disk error while downloading {did} ({_why(exc)}); the store was left as it was: "
            "free some space or fix OFFBENCH_HOME and run the download again"
        ) from None
    shutil.rmtree(parts, ignore_errors=True)
    return final


def _expected_hashes(did: str, files: dict[str, Any]) -> dict[str, str]:
    """The mirror's sha256s; a standard id must also match the bundled catalog, so a mirror
    cannot serve different bytes under a standard name."""
    expected = {n: files[n]["sha256"] for n in FILES}
    try:
        from offbench.data.catalog import load_catalog

        std = load_catalog().get(did)
    except (ModuleNotFoundError, OffbenchError):
        std = None
    if std:
        listed = {**std.get("files", {}), store.MANIFEST: std.get("manifest", {})}
        for name, info in listed.items():
            if name in expected and info.get("sha256") != expected[name]:
                raise OffbenchError(
                    f"mirror lists {did} with a {name} whose sha256 differs from offbench's "
                    "standard catalog; refusing it: use a mirror of the official datasets"
                )
    return expected


def _download_dir(did: str) -> Path:
    path = store.offbench_home() / "downloads" / _rel_dir(did)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _fetch(remote: str, rel: str, part: Path, size: int, progress: Progress | None) -> None:
    """Bring ``part`` to ``size`` bytes of the mirror's ``rel``, resuming what is there."""
    have = part.stat().st_size if part.exists() else 0
    if have > size:  # not a prefix of this file: start over
        part.unlink()
        have = 0
    if have == size:
        return
    if _is_http(remote):
        url = _url(remote, rel)
        resp = _urlopen(remote, url, offset=have)
        with resp:
            if have and resp.status != 206:  # the server ignored Range: take it from the top
                have = 0
            _copy_stream(resp, part, have, size, progress, url)
    else:
        src = _local_root(remote) / rel
        try:
            f = open(src, "rb")
        except FileNotFoundError:
            raise OffbenchError(
                f"{src} is missing from mirror '{remote}'; republish the mirror"
            ) from None
        with f:
            f.seek(have)
            _copy_stream(f, part, have, size, progress, str(src))
    got = part.stat().st_size
    if got < size:
        raise OffbenchError(
            f"the transfer of {rel} from mirror '{remote}' stopped at {got:,} of {size:,} bytes "
            "(connection dropped); nothing was installed: run the same download again to resume"
        )


def _copy_stream(src, part: Path, have: int, size: int, progress: Progress | None,
                 where: str) -> None:
    """Append ``src`` to ``part`` up to ``size`` bytes; a dropped source just ends early
    (the caller's size check reports it), a failing disk raises ``OSError``."""
    with open(part, "r+b" if have else "wb") as out:
        out.seek(have)
        out.truncate()
        done = have
        while done < size:
            try:
                block = src.read(min(_CHUNK, size - done))
            except (OSError, http.client.HTTPException):
                break  # connection reset or incomplete read: keep what arrived
            if not block:
                break
            out.write(block)
            done += len(block)
            if progress:
                progress(done)


# ---- publish --------------------------------------------------------------------------


def publish(dataset_ids: list[str], to: str | Path) -> Path:
    """Write installed datasets into the mirror at ``to`` and update its ``index.json``.

    A published id is immutable there too: different content under an id the mirror
    already lists is refused. Files appear by atomic rename, the index last.
    """
    root = Path(to).expanduser()
    index_path = root / INDEX
    if index_path.exists():
        index = fetch_index(str(root))
    else:
        index = {"format": "offbench-mirror/1", "datasets": {}}
    ids = [str(parse_id(d)) for d in dataset_ids]
    for did in ids:
        if not store.is_installed(did):
            raise OffbenchError(
                f"{did} is not installed, so it cannot be published.{did_you_mean(did, store.installed_ids())}"
            )
        problems = store.verify(did)
        if problems:
            raise OffbenchError(f"{did} is damaged ({'; '.join(problems)}); it was not published")
    try:
        for did in ids:
            index["datasets"][did] = _publish_one(did, root, index["datasets"].get(did))
        _atomic_write(index_path, json.dumps(index, indent=2, sort_keys=True).encode() + b"\n")
    except OSError as exc:
        raise OffbenchError(f"cannot write the mirror at {root}: {_why(exc)}") from None
    return root


def _publish_one(did: str, root: Path, listed: dict | None) -> dict[str, Any]:
    src = store.dataset_dir(did)
    manifest = store.read_manifest(src)
    rel = _rel_dir(did)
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
    dest = root / rel
    dest.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        _atomic_write(dest / name, (src / name).read_bytes())
    return {"files": files, "metadata": manifest["metadata"]}


def _atomic_write(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
