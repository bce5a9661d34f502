"""`offbench datasets ...`: list, info, verify, export, delete."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from offbench.cli import app
from offbench.cli._common import console, fail, fitted_table, print_json
from offbench.data import (
    catalog_entries,
    dataset_rows,
    load_dataset,
    measures,
    not_installed,
    store,
)
from offbench.data.ids import parse_id
from offbench.data.minari_io import export_to_minari, minari_root

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


datasets_app = typer.Typer(
    help="List, inspect, verify, export and delete datasets.", no_args_is_help=True
)
app.add_typer(datasets_app, name="datasets")


@datasets_app.command("list")
def list_cmd(
    json_out: JsonOpt = False,
    remote: Annotated[
        str | None, typer.Option("--remote", help="List what this mirror offers (URL or path).")
    ] = None,
) -> None:
    """The standard catalog and the local store, with installed/verified status."""
    rows = dataset_rows(remote=remote)
    if json_out:
        print_json(rows)
        return
    console.print(fitted_table(
        Text(f"datasets (store: {store.datasets_root()})"),
        ("id", "env", "steps", "episodes", "size", "status"), [_list_row(r) for r in rows],
        whole=("id",), drop=("env", "episodes", "size"), right=("steps", "episodes", "size")))
    if not rows:
        console.print("no datasets yet: `offbench collect ...` or `offbench download ID`")


def _list_row(r: dict) -> tuple:
    # Ids, statuses and metadata may come from a hostile mirror or manifest: the caller
    # shows them as plain Text, never parsed as rich markup (a stray '[/]' would crash).
    size = f"{r['size'] / 1e6:.2f} MB" if r.get("size") else ""
    status = r["status"] + (f": {'; '.join(r['problems'])}" if r.get("problems") else "")
    if r.get("superseded_by"):
        status += f" (superseded by {r['superseded_by']})"
    return (r["id"], r.get("env_id") or "", r.get("total_steps") or "",
            r.get("total_episodes") or "", size, status)


@datasets_app.command("info")
def info_cmd(
    dataset_id: Annotated[str, typer.Argument(help="Dataset id.")], json_out: JsonOpt = False
) -> None:
    """Metadata of a dataset: env, size, episodes, sha256, reference scores, provenance."""
    did = str(parse_id(dataset_id))
    info = _info(did)
    if json_out:
        print_json(info)
    else:
        console.print(_info_table(did, info))


def _info(did: str) -> dict:
    if store.exists(did):  # installed, or a damaged folder (load_installed says why)
        ds = store.load_installed(did, check=False)
        manifest = store.load_manifest(store.dataset_dir(did), did)
        # Shown, not trusted: info must describe a damaged dataset too, and say so.
        problems = store.verify(did)
        return {
            "id": did,
            "installed": True,
            "status": "DAMAGED: " + "; ".join(problems) if problems else "verified",
            "path": str(store.dataset_dir(did)),
            "files": manifest["files"],
            "metadata": manifest.get("metadata", {}),
            **ds.episode_summary(),
            **_measures(did, ds, manifest["files"][store.DATA_FILE]["sha256"]),
        }
    entry = catalog_entries().get(did)
    if entry is not None:
        # Described from the catalog, not downloaded: info never changes the store.
        return {**entry, **measures.standard_fields(did, entry), "id": did, "installed": False,
                "status": f"not installed; `offbench download {did}` installs it"}
    ds = load_dataset(did, download=False)  # a local Minari dataset, or a did-you-mean error
    return {
        "id": did,
        "installed": False,
        "source": "minari",
        "metadata": ds.metadata,
        "total_steps": len(ds),
        "total_episodes": ds.num_episodes,
        **ds.episode_summary(),
        **measures.dataset_fields(ds),
    }


def _measures(did: str, ds, sha256: str) -> dict:
    """TQ and SACo: the catalog's for the standard bytes, else measured on this copy."""
    entry = catalog_entries().get(did)
    listed = (entry or {}).get("files", {}).get(store.DATA_FILE, {}).get("sha256")
    if entry is not None and listed == sha256:
        return measures.standard_fields(did, entry)
    return measures.dataset_fields(ds)


def _info_table(did: str, info: dict) -> Table:
    """The info as a two-column table; metadata is the dataset's own, so every value is
    shown as text rather than trusted to have a type."""
    meta = info.get("metadata") if isinstance(info.get("metadata"), dict) else {}
    table = Table(title=Text(did), show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")

    def add(k, v):
        if v is not None and v != "":
            table.add_row(k, Text(str(v)))

    add("installed", info["installed"])
    add("status", info.get("status"))
    add("path", info.get("path"))
    add("env", meta.get("env_id"))
    add("steps", meta.get("total_steps") or info.get("total_steps"))
    add("episodes", meta.get("total_episodes") or info.get("total_episodes"))
    for name, f in (info.get("files") or {}).items():
        add(f"{name} size", f"{f['size']:,} bytes")
        add(f"{name} sha256", f["sha256"])
    for k, v in _return_rows(info):
        add(k, v)
    for k, v in _measure_rows(info):
        add(k, v)
    add("ref_min_score", _ref(meta, "min"))
    add("ref_max_score", _ref(meta, "max"))
    add("algorithm_name", meta.get("algorithm_name"))
    recipe = meta.get("recipe") or {}
    add("recipe", recipe.get("command") if isinstance(recipe, dict) else recipe)
    add("seed", meta.get("seed"))
    versions = meta.get("versions")
    if isinstance(versions, dict):
        add("versions", ", ".join(f"{k} {v}" for k, v in versions.items()))
    return table


def _return_rows(info: dict) -> list[tuple[str, str]]:
    """Returns over complete episodes; the budget-cut episode and fragments apart."""
    if "complete_episodes" not in info:  # a catalog entry: its one recorded mean
        mean = info.get("mean_return")
        shown = isinstance(mean, (int, float)) and not isinstance(mean, bool)
        return [("mean return (catalog)", f"{mean:.2f}")] if shown else []
    n = info["complete_episodes"]
    limit = f", or the {info['time_limit']}-step time limit" if info.get("time_limit") else ""
    rows = [("complete episodes", f"{n:,} (ended by termination{limit})")]
    if n:
        rows.append(("episode return", f"mean {info['mean_return']:.2f} (min "
                     f"{info['min_return']:.1f}, max {info['max_return']:.1f}; complete episodes)"))
    for cut in info["cut_episodes"]:
        rows.append(("cut episode", f"episode {cut['episode']:,}: {cut['length']:,} steps, "
                     f"return {cut['return']:.1f} (stopped by the collection budget; "
                     "not in the returns above)"))
    if info["fragment_episodes"]:
        rows.append(("fragments", f"{info['fragment_episodes']:,} episodes end before "
                     "termination or the time limit (samples, not whole trajectories)"))
    return rows


def _measure_rows(info: dict) -> list[tuple[str, str]]:
    """TQ and SACo with what they are relative to, or why there is none."""
    detail = info.get("measures") if isinstance(info.get("measures"), dict) else {}
    tq, saco = info.get("tq"), info.get("saco")
    rows = [("TQ", f"{tq:.3f} (mean return, 0 = ref min, 1 = ref max)" if tq is not None
             else f"none: {detail.get('tq_note') or detail.get('note') or 'not recorded'}")]
    if saco is not None:
        rows.append(("SACo", f"{saco:.3f} ({detail.get('unique_pairs')} unique (state, action) "
                             f"pairs / {detail.get('reference_unique_pairs')} in "
                             f"{detail.get('saco_reference')}; {detail.get('counting')})"))
    else:
        rows.append(("SACo", "none: " + str(detail.get("saco_note") or detail.get("note")
                                           or "not recorded")))
    return rows


def _ref(meta: dict, which: str) -> str | None:
    v = meta.get(f"ref_{which}_score")
    if v is None:
        return None
    src = meta.get(f"ref_{which}_source")
    text = f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)
    return text + (f" ({src})" if src else "")


@datasets_app.command("verify")
def verify_cmd(
    dataset_id: Annotated[
        str | None, typer.Argument(help="Dataset id (default: all installed).")
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Re-hash installed files and re-check their content; exits 1 if any is damaged."""
    if dataset_id is not None:
        did = str(parse_id(dataset_id))
        if not store.exists(did):
            raise not_installed(did, consequence=", so there is nothing to verify")
        results = {did: store.verify(did, content=True)}
    else:
        results = {
            e.id: [e.problem] if e.manifest is None else store.verify(e.id, content=True)
            for e in store.scan()
        }
    if json_out:
        print_json({i: {"ok": not p, "problems": p} for i, p in results.items()})
    else:
        for i, problems in results.items():
            if problems:
                console.print(f"[red]DAMAGED[/] {escape(i)}: {escape('; '.join(problems))}",
                              soft_wrap=True)
            else:
                console.print(f"[green]ok[/] {escape(i)}")
        if not results:
            console.print("no datasets installed")
    if any(results.values()):
        raise typer.Exit(1)


@datasets_app.command("delete")
def delete_cmd(
    dataset_id: Annotated[str, typer.Argument(help="Dataset id.")],
    force: Annotated[
        bool,
        typer.Option("--force", help="Also remove a damaged dataset folder (no valid manifest)."),
    ] = False,
) -> None:
    """Remove an installed dataset from the local store."""
    did = str(parse_id(dataset_id))
    if not store.exists(did):
        raise not_installed(did, consequence=", so there is nothing to delete")
    store.delete(did, force=force)
    console.print(f"deleted {did}")


@datasets_app.command("export")
def export_cmd(
    dataset_id: Annotated[str, typer.Argument(help="Dataset id.")],
    to_minari: Annotated[bool, typer.Option("--to-minari", help="Write a Minari dataset.")] = False,
    minari_id: Annotated[
        str | None, typer.Option("--minari-id", help="Minari id to write (default: the same id).")
    ] = None,
) -> None:
    """Export a dataset to another format (Minari, through Minari's public API)."""
    if not to_minari:
        fail("choose a target format: --to-minari")

    did = str(parse_id(dataset_id))
    if did in catalog_entries() and not store.exists(did):
        # Export reads the local copy only: downloading is `offbench download`'s job.
        raise not_installed(did, consequence=", so there is nothing to export")
    target = export_to_minari(load_dataset(did, download=False), minari_id)
    console.print(f"wrote Minari dataset {target} under {minari_root()}", markup=False)
