"""`offbench collect`: record a dataset from a behaviour policy into the store."""

from __future__ import annotations

import os
import sys
from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from offbench.cli import app
from offbench.cli._common import console, err_console, fail, print_json
from offbench.collect import POLICIES, WriteFailedError, check_request, collect
from offbench.data import store


def split_pairs(pairs: list[str]) -> dict[str, str]:
    """``--opt key=value`` flags as a dict; each key at most once."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            fail(f"--opt {pair!r}: expected key=value")
        if key in out:
            fail(f"--opt {key} is given twice ({out[key]!r} and {value!r}); give it once")
        out[key] = value
    return out


def _exit_after_failed_write(exc: WriteFailedError) -> None:
    """Say why and leave at once: freeing HDF5's broken file ids at exit can segfault."""
    err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(2)


@app.command("collect")
def collect_cmd(
    env: Annotated[
        str,
        typer.Option(
            "--env", help="Gymnasium env id with a Discrete action space, e.g. CartPole-v1."
        ),
    ],
    dataset_id: Annotated[
        str, typer.Option("--id", help="Dataset id to write, namespace/name-vN.")
    ],
    steps: Annotated[int, typer.Option("--steps", help="Number of env steps to record.")] = 10_000,
    policy: Annotated[
        str, typer.Option("--policy", help=f"Behaviour policy: {', '.join(sorted(POLICIES))}.")
    ] = "random",
    seed: Annotated[int, typer.Option("--seed", help="Seed for the env and the policy.")] = 0,
    opt: Annotated[
        list[str] | None, typer.Option("--opt", help="Policy option key=value (repeatable).")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Collect a dataset with a behaviour policy; it becomes visible only when complete."""
    options = split_pairs(opt or [])
    try:
        did = _collect_with_progress(env, policy, steps, seed, dataset_id, options,
                                     quiet or json_out)
    except WriteFailedError as exc:
        _exit_after_failed_write(exc)

    manifest = store.read_manifest(store.dataset_dir(did))
    result = {
        "id": did,
        "path": str(store.dataset_dir(did)),
        **manifest["files"]["data.h5"],
        "total_steps": manifest["metadata"]["total_steps"],
        "total_episodes": manifest["metadata"]["total_episodes"],
    }
    if json_out:
        print_json(result)
    else:
        console.print(
            f"[green]wrote[/] {did}: {result['total_steps']} steps, "
            f"{result['total_episodes']} episodes, {result['size']:,} bytes, "
            f"sha256 {result['sha256'][:16]}…"
        )


def _collect_with_progress(env: str, policy: str, steps: int, seed: int, dataset_id: str,
                           options: dict[str, str], quiet: bool) -> str:
    check_request(steps, seed, dataset_id)  # a bad id or target is refused before any bar
    with Progress(
        TextColumn("[bold]collect"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
        disable=quiet,
        transient=False,
    ) as progress:
        task = progress.add_task("collect", total=steps, info="")

        def on_step(done: int, episodes: int, ret: float | None) -> None:
            info = f"episodes {episodes}" + (f"  last return {ret:.1f}" if ret is not None else "")
            progress.update(task, completed=done, info=info)

        return collect(env, policy, steps, seed, dataset_id, options=options, on_step=on_step)
