"""`offbench datasets ...`: list, info, verify, export, delete."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from offbench.cli import datasets_app
from offbench.cli._common import console, fail, print_json
from offbench.data import catalog_entries, dataset_rows, known_ids, load_dataset, store
from offbench.data.ids import parse_id
from offbench.errors import did_you_mean

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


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
    table = Table(title=f"datasets (store: {store.datasets_root()})")
    for col in ("id", "env", "steps", "episodes", "size", "status"):
        table.add_column(col, justify="right" if col in ("steps", "episodes", "size") else "left")
    for r in rows:
        size = f"{r['size'] / 1e6:.2f} MB" if r.get("size") else ""
        table.add_row(
            r["id"],
            r.get("env_id") or "",
            str(r.get("total_steps") or ""),
            str(r.get("total_episodes") or ""),
            size,
            r["status"],
        )
    console.print(table)
    if not rows:
        console.print("no datasets yet: `offbench collect ...` or `offbench download ID`")


@datasets_app.command("info")
def info_cmd(
    dataset_id: Annotated[str, typer.Argument(help="Dataset id.")], json_out: JsonOpt = False
) -> None:
    """Metadata of a dataset: env, size, episodes, sha256, reference scores, provenance."""
    did = str(parse_id(dataset_id))
    manifest = store.read_manifest(store.dataset_dir(did)) if store.is_installed(did) else None
    if manifest is None:
        entry = catalog_entries().get(did)
        if entry is None:
            ds = load_dataset(did)  # a local Minari dataset, or a did-you-mean error
            info = {
                "id": did,
                "installed": False,
                "source": "minari",
                "metadata": ds.metadata,
                "total_steps": len(ds),
                "total_episodes": ds.num_episodes,
            }
        else:
            info = {"id": did, "installed": False, **entry}
    else:
        ds = store.load_installed(did, check=False)
        rets = ds.episode_returns
        info = {
            "id": did,
            "installed": True,
            "path": str(store.dataset_dir(did)),
            "files": manifest["files"],
            "metadata": manifest["metadata"],
            "mean_return": float(rets.mean()),
            "min_return": float(rets.min()),
            "max_return": float(rets.max()),
        }
    if json_out:
        print_json(info)
        return
    meta = info.get("metadata", {})
    table = Table(title=did, show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")

    def add(k, v):
        if v is not None and v != "":
            table.add_row(k, str(v))

    add("installed", info["installed"])
    add("path", info.get("path"))
    add("env", meta.get("env_id"))
    add("steps", meta.get("total_steps") or info.get("total_steps"))
    add("episodes", meta.get("total_episodes") or info.get("total_episodes"))
    for name, f in (info.get("files") or {}).items():
        add(f"{name} size", f"{f['size']:,} bytes")
        add(f"{name} sha256", f["sha256"])
    if info.get("mean_return") is not None:
        spread = (
            f" (min {info['min_return']:.1f}, max {info['max_return']:.1f})"
            if "min_return" in info
            else ""
        )
        add("episode return", f"mean {info['mean_return']:.2f}{spread}")
    add("ref_min_score", _ref(meta, "min"))
    add("ref_max_score", _ref(meta, "max"))
    add("algorithm_name", meta.get("algorithm_name"))
    recipe = meta.get("recipe") or {}
    add("recipe", recipe.get("command") if isinstance(recipe, dict) else recipe)
    add("seed", meta.get("seed"))
    add("versions", ", ".join(f"{k} {v}" for k, v in (meta.get("versions") or {}).items()))
    console.print(table)


def _ref(meta: dict, which: str) -> str | None:
    v = meta.get(f"ref_{which}_score")
    if v is None:
        return None
    src = meta.get(f"ref_{which}_source")
    return f"{v:g}" + (f" ({src})" if src else "")


@datasets_app.command("verify")
def verify_cmd(
    dataset_id: Annotated[
        str | None, typer.Argument(help="Dataset id (default: all installed).")
    ] = None,
    json_out: JsonOpt = False,
) -> None:
    """Re-hash installed files; exits 1 if any dataset is damaged."""
    if dataset_id is not None:
        did = str(parse_id(dataset_id))
        if not store.is_installed(did):
            fail(
                f"{did} is not installed.{did_you_mean(did, known_ids())} "
                "`offbench datasets list` shows what is"
            )
        ids = [did]
    else:
        ids = store.installed_ids()
    results = {i: store.verify(i) for i in ids}
    if json_out:
        print_json({i: {"ok": not p, "problems": p} for i, p in results.items()})
    else:
        for i, problems in results.items():
            if problems:
                console.print(f"[red]DAMAGED[/] {i}: {'; '.join(problems)}")
            else:
                console.print(f"[green]ok[/] {i}")
        if not ids:
            console.print("no datasets installed")
    if any(results.values()):
        raise typer.Exit(1)


@datasets_app.command("delete")
def delete_cmd(dataset_id: Annotated[str, typer.Argument(help="Dataset id.")]) -> None:
    """Remove an installed dataset from the local store."""
    did = str(parse_id(dataset_id))
    if not store.is_installed(did) and not store.dataset_dir(did).exists():
        fail(f"{did} is not installed.{did_you_mean(did, store.installed_ids())}")
    store.delete(did)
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
    from offbench.data.minari_io import export_to_minari, minari_root

    target = export_to_minari(load_dataset(dataset_id), minari_id)
    console.print(f"wrote Minari dataset {target} under {minari_root()}")
