"""A standard dataset's bytes already on this machine: the bundled mirror, else the store.

For readers that must not download or install (dataset cards, dataset measures): a copy
is used only when it is whole, the bundled file's sha256 matching the catalog's.
"""

from __future__ import annotations

from typing import Any

from offbench.data import catalog, hdf5, store
from offbench.data.dataset import Dataset
from offbench.errors import OffbenchError


def load_local(dataset_id: str, entry: dict[str, Any]) -> tuple[Dataset | None, str]:
    """(Dataset, where it was read) from the bundled mirror if its bytes match the
    catalog's sha256, else from the local store; (None, why not) otherwise. Nothing is
    downloaded or installed."""
    info = entry.get("files", {}).get(store.DATA_FILE, {})
    path = catalog.bundled_mirror() / str(info.get("path", ""))
    try:
        if info.get("path") and path.is_file() and store.sha256_file(path) == info.get("sha256"):
            arrays, meta, obs, act = hdf5.read_checked(path, where=str(info["path"]))
            return store.dataset_from_arrays(dataset_id, arrays, obs, act, meta), "bundled mirror"
        if store.is_installed(dataset_id):
            return store.load_installed(dataset_id), "installed copy"
    except (OSError, OffbenchError) as exc:
        return None, f"unreadable here ({exc})"
    return None, "not on this machine"
