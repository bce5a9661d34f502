"""Datasets: ids, the flat HDF5 format, the local store, Minari interop, mirrors."""

from __future__ import annotations

import os
import sys

from offbench.data import store
from offbench.data.catalog import load_catalog, standard_ids
from offbench.data.dataset import Dataset
from offbench.data.ids import NotInstalledError, parse_id
from offbench.data.minari_io import load_minari, local_minari_ids
from offbench.data.mirror import default_remote, fetch_index
from offbench.data.mirror import download as fetch
from offbench.errors import InvalidInputError, UnknownIdError, did_you_mean


def known_ids() -> list[str]:
    """Every id offbench can resolve here: installed, standard catalog, local Minari."""
    return sorted(set(store.installed_ids()) | set(local_minari_ids()) | set(standard_ids()))


def load_dataset(dataset_id: str, download: bool = True, remote: str | None = None) -> Dataset:
    """Load a dataset by id as flat transition arrays (see ``Dataset``).

    Looks in offbench's store first, then among local Minari datasets. A standard
    (catalog) id that is not installed yet is downloaded on first use, as D4RL's loader
    does (Minari's ``download`` keyword, D4RL's default): from ``remote``, else
    ``$OFFBENCH_REMOTE``, else the bundled mirror; it is
    verified, installed, and its location printed once on stderr. ``download=False``
    refuses instead (``NotInstalledError``). An id outside the catalog is fetched only
    from a mirror named by ``remote`` or ``$OFFBENCH_REMOTE``.
    """
    did = parsed_id(dataset_id)
    if store.exists(did):  # installed, or damaged: either way the store's answer
        return store.load_installed(did)
    if did in local_minari_ids():
        return load_minari(did)
    standard = did in catalog_entries()
    if download and (standard or remote or os.environ.get("OFFBENCH_REMOTE")):
        return _download_and_load(did, remote)
    if standard:
        raise not_installed(did, python=True)
    hint = did_you_mean(did, known_ids())
    raise UnknownIdError(
        f"unknown dataset '{did}'.{hint} `offbench datasets list` shows what is available"
        + ("" if hint else "; `offbench download ID` fetches a standard one")
    )


def parsed_id(dataset_id: str) -> str:
    """The canonical id; a malformed one close to a known id names it (a missing -v0)."""
    try:
        return str(parse_id(dataset_id))
    except InvalidInputError as exc:
        hint = did_you_mean(dataset_id, known_ids()) if isinstance(dataset_id, str) else ""
        raise InvalidInputError(f"{exc}.{hint}" if hint else str(exc)) from None


def _download_and_load(did: str, remote: str | None) -> Dataset:
    remote = remote or default_remote()
    path = fetch(did, remote=remote)
    # One line, as D4RL prints its downloads: where the bytes now live, for `du` or `rm`.
    print(f"offbench: installed {did} at {path} (from {remote})", file=sys.stderr)
    return store.load_installed(did)


def not_installed(did: str, python: bool = False, consequence: str = "") -> NotInstalledError:
    """The error for an id the store lacks, saying how to get it.

    ``consequence`` (e.g. ", so there is nothing to delete") follows "is not installed";
    ``python`` adds the ``load_dataset`` call beside the command. A non-standard id gets
    a did-you-mean (never itself) instead of a download hint.
    """
    if did in catalog_entries():
        fix = f"run `offbench download {did}`" + (
            f" or call load_dataset('{did}', download=True)" if python else "")
        return NotInstalledError(f"dataset {did} is not installed{consequence}; {fix}")
    hint = did_you_mean(did, known_ids())
    return NotInstalledError(f"dataset {did} is not installed{consequence}.{hint} "
                             "`offbench datasets list` shows what is")


def catalog_entries() -> dict[str, dict]:
    """The standard catalog (id -> entry), empty while no catalog is bundled."""
    return load_catalog()


def dataset_rows(remote: str | None = None) -> list[dict]:
    """One row per known dataset: catalog or mirror entries merged with the local store."""
    if remote is not None:
        # Every entry checked: a damaged mirror is one line naming the bad entry.
        offered = fetch_index(remote)["datasets"]
    else:
        offered = catalog_entries()
    rows: dict[str, dict] = {}
    for did, entry in offered.items():
        rows[did] = _offered_row(did, entry)
    for entry in store.scan():
        _merge_store_row(rows, entry, offered.get(entry.id), remote)
    for did in local_minari_ids():
        rows.setdefault(did, {"id": did, "standard": False, "status": "minari (local)"})
    return [rows[k] for k in sorted(rows)]


def _offered_row(did: str, entry) -> dict:
    """A catalog or mirror entry as a row; a malformed one is shown, not a traceback."""
    row = {"id": did, "env_id": None, "total_steps": None, "total_episodes": None,
           "size": None, "standard": True, "status": "not installed"}
    if not isinstance(entry, dict):
        return {**row, "status": "listed, malformed entry"}
    meta = entry.get("metadata", entry)
    meta = meta if isinstance(meta, dict) else {}
    files = entry.get("files")
    files = files if isinstance(files, dict) else {}
    sizes = [f.get("size") for f in files.values() if isinstance(f, dict)]
    row.update(
        env_id=meta.get("env_id") if isinstance(meta.get("env_id"), str) else None,
        total_steps=meta.get("total_steps"),
        total_episodes=meta.get("total_episodes"),
        size=sum(x for x in sizes if isinstance(x, int) and x > 0) or None,
    )
    if isinstance(entry.get("superseded_by"), str):
        row["superseded_by"] = entry["superseded_by"]
    return row


def _merge_store_row(rows: dict[str, dict], entry, std, remote: str | None) -> None:
    """The store's view of one dataset folder (installed, damaged or unreadable)."""
    row = rows.setdefault(entry.id, {"id": entry.id, "standard": False})
    if entry.manifest is None:
        unreadable = (entry.problem or "").startswith("unreadable")
        row.update(status="unreadable" if unreadable else "DAMAGED", problems=[entry.problem],
                   size=None)
        return
    manifest = entry.manifest
    meta = manifest.get("metadata", {})
    problems = store.verify(entry.id)
    row.update(
        env_id=meta.get("env_id"),
        total_steps=meta.get("total_steps"),
        total_episodes=meta.get("total_episodes"),
        size=sum(f["size"] for f in manifest["files"].values()),
        status="DAMAGED" if problems else "installed, verified",
    )
    if problems:
        row["problems"] = problems
    if isinstance(std, dict) and not problems and isinstance(std.get("files"), dict):
        # Only data.h5 is compared: a mirror lists manifest.json too, the catalog does not.
        listed = std["files"].get(store.DATA_FILE)
        listed = listed.get("sha256") if isinstance(listed, dict) else None
        if listed and listed.lower() != manifest["files"][store.DATA_FILE]["sha256"]:
            row["status"] = "installed, differs from " + ("mirror" if remote else "catalog")
