"""`offbench download` and `offbench datasets publish`: moving datasets through mirrors."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import (
    BarColumn,
    DownloadColumn,
    Progress,
    TextColumn,
    TimeRemainingColumn,
    TransferSpeedColumn,
)

from offbench.cli import app
from offbench.cli._common import console, print_json
from offbench.cli.datasets import datasets_app
from offbench.data import mirror, store


@app.command("download")
def download_cmd(
    dataset_id: Annotated[str, typer.Argument(help="Dataset id, e.g. offbench/cartpole/dqlrnd-v0.")],
    remote: Annotated[
        str | None,
        typer.Option("--remote", help="Mirror URL (http://, https://, file://) or folder; "
                     "default $OFFBENCH_REMOTE, else the bundled datasets/ mirror."),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Fetch a dataset from a mirror, verify its sha256 and install it atomically.

    A cut-off download is resumed by running the same command again.
    """
    remote = remote or mirror.default_remote()
    with Progress(
        TextColumn(f"[bold]download[/] {escape(dataset_id)}"), BarColumn(), DownloadColumn(),
        TransferSpeedColumn(), TimeRemainingColumn(),
        console=console, disable=json_out, transient=True,
    ) as progress:
        task = progress.add_task("download", total=None)

        def on_bytes(done: int, total: int) -> None:
            progress.update(task, completed=done, total=total)

        path = mirror.download(dataset_id, remote=remote, progress=on_bytes)
    manifest = store.read_manifest(path) or {}
    data = manifest.get("files", {}).get(store.DATA_FILE, {})
    result = {"id": manifest.get("id", dataset_id), "path": str(path), "remote": remote,
              "sha256": data.get("sha256"), "size": data.get("size"), "verified": True}
    if json_out:
        print_json(result)
    else:
        console.print(f"[green]installed[/] {escape(result['id'])} ({result['size']:,} bytes, "
                      f"sha256 {result['sha256'][:16]}… verified) at {escape(str(path))}")


@datasets_app.command("publish")
def publish_cmd(
    dataset_ids: Annotated[list[str], typer.Argument(help="Installed dataset ids to publish.")],
    to: Annotated[Path, typer.Option("--to", help="Mirror folder to write (created if needed); "
                                     "host it with any static file server.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
) -> None:
    """Write installed datasets into a mirror folder (index.json plus files)."""
    root = mirror.publish(dataset_ids, to)
    dataset_ids = sorted(set(dataset_ids))
    if json_out:
        print_json({"mirror": str(root), "published": dataset_ids})
    else:
        where = escape(str(root))  # --to is the user's path: shown, not parsed as markup
        console.print(f"[green]published[/] {len(dataset_ids)} dataset(s) to {where}; serve "
                      f"it e.g. with `python -m http.server -d {where}` and "
                      "`offbench download ID --remote http://HOST:8000`")
