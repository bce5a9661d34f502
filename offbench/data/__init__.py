"""Datasets: ids, the flat HDF5 format, the local store, Minari interop, mirrors."""

from __future__ import annotations

from offbench.data.dataset import Dataset
from offbench.errors import OffbenchError, did_you_mean


def known_ids() -> list[str]:
    """Every id offbench can resolve here: installed, standard catalog, local Minari."""
    from offbench.data import store
    from offbench.data.minari_io import local_minari_ids

    ids = set(store.installed_ids()) | set(local_minari_ids())
    try:
        from offbench.data.catalog import standard_ids

        ids |= set(standard_ids())
    except ModuleNotFoundError:
        pass
    return sorted(ids)


def load_dataset(dataset_id: str, download: bool = False) -> Dataset:
    """Load a dataset by id as flat transition arrays (see ``Dataset``).

    Looks in offbench's store first, then among local Minari datasets; with
    ``download=True`` a missing standard dataset is fetched from the mirror.
    """
    from offbench.data import store
    from offbench.data.ids import parse_id
    from offbench.data.minari_io import load_minari, local_minari_ids

    did = str(parse_id(dataset_id))
    if store.is_installed(did):
        return store.load_installed(did)
    if did in local_minari_ids():
        return load_minari(did)
    if download:
        from offbench.data.mirror import download as fetch

        fetch(did)
        return store.load_installed(did)
    hint = did_you_mean(did, known_ids())
    raise OffbenchError(
        f"unknown dataset '{did}'.{hint} `offbench datasets list` shows what is available"
        + ("" if hint else "; `offbench download ID` fetches a standard one")
    )


def catalog_entries() -> dict[str, dict]:
    """The standard catalog (id -> entry), empty while no catalog is bundled."""
    try:
        from offbench.data.catalog import load_catalog
    except ModuleNotFoundError:
        return {}
    return load_catalog()


def dataset_rows(remote: str | None = None) -> list[dict]:
    """One row per known dataset: catalog or mirror entries merged with the local store."""
    from offbench.data import store
    from offbench.data.minari_io import local_minari_ids

    if remote is not None:
        from offbench.data.mirror import fetch_index

        offered = fetch_index(remote).get("datasets", {})
    else:
        offered = catalog_entries()
    rows: dict[str, dict] = {}
    for did, entry in offered.items():
        meta = entry.get("metadata", entry)
        files = entry.get("files", {})
        rows[did] = {
            "id": did,
            "env_id": meta.get("env_id"),
            "total_steps": meta.get("total_steps"),
            "total_episodes": meta.get("total_episodes"),
            "size": sum(f.get("size", 0) for f in files.values()) or None,
            "standard": True,
            "status": "not installed",
        }
    for did in store.installed_ids():
        manifest = store.read_manifest(store.dataset_dir(did)) or {}
        meta = manifest.get("metadata", {})
        problems = store.verify(did)
        row = rows.setdefault(did, {"id": did, "standard": False})
        row.update(
            env_id=meta.get("env_id"),
            total_steps=meta.get("total_steps"),
            total_episodes=meta.get("total_episodes"),
            size=sum(f["size"] for f in manifest.get("files", {}).values()),
            status="DAMAGED" if problems else "installed, verified",
        )
        std = offered.get(did)
        if std and not problems:
            std_sha = {n: f.get("sha256") for n, f in std.get("files", {}).items()}
            mine = {n: f["sha256"] for n, f in manifest.get("files", {}).items()}
            if std_sha and std_sha != mine:
                row["status"] = "installed, differs from catalog"
    for did in local_minari_ids():
        rows.setdefault(did, {"id": did, "standard": False, "status": "minari (local)"})
    return [rows[k] for k in sorted(rows)]
