"""The standard catalog: ``datasets/catalog.json``, written by ``scripts/build_catalog.py``.

The catalog says what offbench calls standard: per id the env and its version, sizes, the
sha256 of every file, reference scores with their sources, the data's mean return, and the
exact ``offbench collect`` command that made it. The bundled mirror (``datasets/index.json``
and the files beside it) holds the bytes; a download of a standard id from any mirror must
match the catalog's sha256s.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

from offbench.errors import DamagedDataError, UnknownIdError, did_you_mean

CATALOG = "catalog.json"


def bundled_mirror() -> Path:
    """The ``datasets/`` folder at the repository root (a mirror of the standard datasets).

    Located from this file, not from the top-level package, so ``data/`` needs neither
    ``offbench/__init__`` nor ``mirror.py`` to find it.
    """
    return Path(__file__).resolve().parents[2] / "datasets"


def catalog_path() -> Path:
    return bundled_mirror() / CATALOG


def load_catalog() -> dict[str, dict[str, Any]]:
    """id -> catalog entry; empty if no catalog is bundled (e.g. a bare wheel install)."""
    path = catalog_path()
    if not path.exists():
        return {}
    return dict(_load(str(path), path.stat().st_mtime_ns))


@functools.lru_cache(maxsize=4)
def _load(path: str, _mtime: int) -> dict[str, dict[str, Any]]:
    try:
        data = json.loads(Path(path).read_text())
        datasets = dict(data["datasets"])
        if not all(isinstance(v, dict) for v in datasets.values()):
            raise TypeError("entry")
        return datasets
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DamagedDataError(
            f"the standard catalog {path} is unreadable ({type(exc).__name__}); "
            "restore it from git or regenerate it with scripts/build_catalog.py"
        ) from None


def standard_ids() -> list[str]:
    """Ids of the standard datasets, sorted."""
    return sorted(load_catalog())


def entry(dataset_id: str) -> dict[str, Any]:
    """The catalog entry of a standard id, or a did-you-mean error."""
    cat = load_catalog()
    if dataset_id not in cat:
        raise UnknownIdError(
            f"'{dataset_id}' is not a standard dataset.{did_you_mean(dataset_id, cat)} "
            "`offbench datasets list` shows the catalog"
        )
    return cat[dataset_id]
