"""Dataset ids: ``namespace/name-vN``, laid out on disk as Minari lays them out.

An id becomes a path under the store, a mirror or Minari's folder, so it is parsed
strictly: every segment is a plain name (letters, digits, ``_ . -``, not starting with
a dot or a dash), and nothing else (``..``, ``/abs``, ``a//b``, backslashes, NUL,
spaces) gets through. :func:`join_under` then also checks the resolved path.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from offbench.errors import InvalidInputError, NotInstalledError  # noqa: F401 (re-exported)

MAX_ID_LENGTH = 200
MAX_SEGMENT_LENGTH = 80
MAX_SEGMENTS = 8
_SEGMENT = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")
_LAST = re.compile(r"^(?P<name>[A-Za-z0-9_][A-Za-z0-9_.\-]*?)-v(?P<v>0|[1-9][0-9]{0,8})$")
_FIX = "use namespace/name-vN with letters, digits, '_', '.', '-', e.g. offbench/cartpole/random-v0"


@dataclass(frozen=True)
class DatasetId:
    namespace: str | None
    name: str
    version: int

    def __str__(self) -> str:
        base = f"{self.name}-v{self.version}"
        return f"{self.namespace}/{base}" if self.namespace else base

    def with_version(self, version: int) -> DatasetId:
        return DatasetId(self.namespace, self.name, version)

    @property
    def parts(self) -> tuple[str, ...]:
        """The path segments, e.g. ``('offbench', 'cartpole', 'random-v0')``."""
        ns = tuple(self.namespace.split("/")) if self.namespace else ()
        return (*ns, f"{self.name}-v{self.version}")


def _refuse(dataset_id: object, why: str) -> InvalidInputError:
    return InvalidInputError(f"{dataset_id!r} is not a dataset id ({why}): {_FIX}")


def parse_id(dataset_id: str) -> DatasetId:
    """Parse ``namespace/name-vN``; anything that is not a safe relative name is refused."""
    if not isinstance(dataset_id, str):
        raise _refuse(dataset_id, "not a string")
    if len(dataset_id) > MAX_ID_LENGTH:
        raise _refuse(dataset_id[:40] + "...", f"longer than {MAX_ID_LENGTH} characters")
    did = dataset_id.strip()
    if not did or did.startswith("/"):
        raise _refuse(dataset_id, "empty" if not did else "an absolute path")
    segments = did.split("/")
    if len(segments) > MAX_SEGMENTS:
        raise _refuse(dataset_id, f"more than {MAX_SEGMENTS} segments")
    for seg in segments:
        if seg in ("", ".", ".."):
            raise _refuse(dataset_id, f"segment {seg!r} is not allowed")
        if len(seg) > MAX_SEGMENT_LENGTH:
            raise _refuse(dataset_id, f"a segment is longer than {MAX_SEGMENT_LENGTH}")
        if not _SEGMENT.match(seg):
            raise _refuse(dataset_id, f"segment {seg!r} has a leading dot/dash or odd characters")
        if "__" in seg:
            # Run folders and leaderboard files spell '/' as '__'; a '__' of its own would
            # make a/b__c-v0 and a__b/c-v0 share one folder.
            raise _refuse(dataset_id, f"segment {seg!r} contains '__'")
    m = _LAST.match(segments[-1])
    if not m:
        raise _refuse(dataset_id, "it does not end in name-vN")
    namespace = "/".join(segments[:-1]) or None
    return DatasetId(namespace, m.group("name"), int(m.group("v")))


def relative_path(dataset_id: str | DatasetId) -> str:
    """``namespace/name-vN`` as a POSIX path relative to a store or mirror root."""
    did = parse_id(dataset_id) if isinstance(dataset_id, str) else dataset_id
    return "/".join(did.parts)


def join_under(root: str | Path, dataset_id: str | DatasetId) -> Path:
    """``root/<namespace>/<name>-vN``, refusing any result that resolves outside ``root``
    (a symlinked namespace folder pointing elsewhere, say)."""
    did = parse_id(dataset_id) if isinstance(dataset_id, str) else dataset_id
    root = Path(root)
    path = root.joinpath(*did.parts)
    base = root.resolve()
    resolved = path.resolve()
    if resolved != base and base not in resolved.parents:
        raise InvalidInputError(
            f"dataset {did} would live at {resolved}, outside {base} (a symlink in the way?); "
            "remove the symlink or use another id"
        )
    return path
