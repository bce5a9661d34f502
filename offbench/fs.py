"""The one way offbench puts files on disk (atomic, durable, readable by others), and the
memory headroom that resource checks compare against.

Every file a user or another process can see (datasets, manifests, mirror indexes,
run files, checkpoints, leaderboards) is written by :func:`atomic_write`: a temp file in
the same folder, fsync, rename over the target, fsync of the folder. A reader sees the
old file or the new one, never a torn one, and a power cut after the call returns loses
nothing.

``tempfile`` creates files 0600 and folders 0700 whatever the umask, which would hide a
published mirror from a static server running as another user; everything made here
gets the modes a plain ``open``/``mkdir`` would (0666/0777 less the umask).

Temp and staging names carry the writer's pid (``.<name>.<pid>.<random>.tmp``), so a
later process can tell a dead writer's leftovers (safe to remove) from a live one's.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
import stat
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

_UMASK_LOCK = threading.Lock()
_TEMP_RE = re.compile(r"^\..*\.(\d+)\.[0-9a-f]{8}\.(tmp|stage)$")


def umask() -> int:
    """The process umask (reading it means setting it, so under a lock)."""
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def file_mode() -> int:
    return 0o666 & ~umask()


def dir_mode() -> int:
    return 0o777 & ~umask()


def temp_name(final_name: str, kind: str = "tmp") -> str:
    """A hidden sibling name for ``final_name`` that records this process's pid."""
    return f".{final_name}.{os.getpid()}.{secrets.token_hex(4)}.{kind}"


def fsync_dir(path: Path) -> None:
    """Make a rename or create inside ``path`` durable (a no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def make_dirs(path: str | Path) -> Path:
    """``mkdir -p`` with the umask's modes (0755 under umask 022)."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True, mode=dir_mode())
    return path


def atomic_write(path: str | Path, data: bytes | str | Callable[[BinaryIO], None]) -> None:
    """Write ``data`` (bytes, text, or a function given the open binary file) to ``path``.

    The parent folder is created if missing. On any error, the target is untouched and
    the temp file removed.
    """
    path = Path(path)
    make_dirs(path.parent)
    tmp = path.parent / temp_name(path.name)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def finish_file(path: str | Path) -> None:
    """Give a file written by someone else (h5py, a download) the umask's mode, durably."""
    path = Path(path)
    with open(path, "rb+") as f:
        os.fsync(f.fileno())
    os.chmod(path, file_mode())


@contextlib.contextmanager
def staging_dir(parent: str | Path, label: str = "staging") -> Iterator[Path]:
    """A fresh hidden folder inside ``parent``, removed on exit unless renamed away.

    Build a dataset or mirror entry in it, then ``os.replace`` it into place: the
    folder appears whole or not at all.
    """
    parent = make_dirs(parent)
    tmp = parent / temp_name(label, "stage")
    tmp.mkdir(mode=dir_mode())
    os.chmod(tmp, dir_mode())  # mkdir's mode is also masked; make it exact
    try:
        yield tmp
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def is_stale_temp(path: Path) -> bool:
    """Whether ``path`` is a temp file or staging folder left by a writer that has died."""
    m = _TEMP_RE.match(path.name)
    return bool(m) and not _pid_alive(int(m.group(1)))


def remove_stale_temps(folder: str | Path, recursive: bool = False) -> list[Path]:
    """Remove dead writers' temp files and staging folders under ``folder``; returns them."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = folder.rglob(".*") if recursive else folder.glob(".*")
    removed = []
    for path in list(found):
        if not is_stale_temp(path):
            continue
        try:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
        except OSError:
            continue
        removed.append(path)
    return removed


def available_memory() -> int | None:
    """Bytes a new allocation can get (the kernel's MemAvailable), if the system says.

    Collection and training check their estimates against it before allocating, so an
    absurd budget is one line instead of a visit from the OOM killer.
    """
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


class NotRegularFileError(OSError):
    """A path that is a device, FIFO or folder where a regular file was expected."""


def open_regular(path: str | Path, follow_symlinks: bool = False) -> int:
    """A read-only fd on ``path``, only if it is a regular file.

    Files named by a manifest or a mirror index are untrusted: a symlink is not followed
    (``OSError`` with ``errno.ELOOP``), a FIFO is not waited on, and a device, FIFO or
    folder raises :class:`NotRegularFileError`. ``FileNotFoundError`` and permission
    errors pass through; callers word them for their own context. A path the user typed
    (``follow_symlinks``) may be a link, but what it ends at must still be a regular file.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)
    if not follow_symlinks:
        flags |= getattr(os, "O_NOFOLLOW", 0)
    fd = os.open(path, flags)
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise NotRegularFileError(f"{path} is not a regular file")
    os.set_blocking(fd, True)
    return fd


class FileTooLargeError(OSError):
    """A file over the size its reader accepts (read no further than that)."""


def read_regular(path: str | Path, max_bytes: int, follow_symlinks: bool = False) -> bytes:
    """All of a regular file of at most ``max_bytes``, opened as :func:`open_regular`
    does; a longer one raises :class:`FileTooLargeError` after reading one byte past the
    cap (``/dev/zero`` behind a link never gets this far: it is not a regular file)."""
    with os.fdopen(open_regular(path, follow_symlinks), "rb") as f:
        raw = f.read(max_bytes + 1)
    if len(raw) > max_bytes:
        raise FileTooLargeError(f"{path} is over {max_bytes:,} bytes")
    return raw
