"""`offbench collect`: record a dataset from a behaviour policy into the store."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from offbench.cli import app
from offbench.cli._common import console, fail, print_json
from offbench.collect import POLICIES, collect


def parse_options(pairs: list[str]) -> dict[str, str]:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            fail(f"--opt {pair!r}: expected key=value")
        out[key] = value
    return out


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
    if steps <= 0:
        fail(f"--steps must be a positive number of env steps, got {steps}")
    options = parse_options(opt or [])
    with Progress(
        TextColumn("[bold]collect"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
        disable=quiet or json_out,
        transient=False,
    ) as progress:
        task = progress.add_task("collect", total=steps, info="")

        def on_step(done: int, episodes: int, ret: float | None) -> None:
            info = f"episodes {episodes}" + (f"  last return {ret:.1f}" if ret is not None else "")
            progress.update(task, completed=done, info=info)

        did = collect(env, policy, steps, seed, dataset_id, options=options, on_step=on_step)
    from offbench.data import store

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
            f"[green]wrote[/] {did}: {result['total_steps']} steps, {result['total_episodes']} episodes, "
            f"{result['size']:,} bytes, sha256 {result['sha256'][:16]}…"
        )
