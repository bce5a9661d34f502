"""`offbench sweep`: run a protocol file's cells, then build its tables."""

from __future__ import annotations

from typing import Annotated, Any

import typer
from rich.text import Text

from offbench.agents import spec
from offbench.cli import app
from offbench.cli._common import (
    console,
    err_console,
    exit_if_excluded,
    fail,
    fitted_table,
    print_json,
)
from offbench.cli.eval import parse_sets
from offbench.report.folders import check_owned, claim_folder, mark_committed
from offbench.report.leaderboard import build_leaderboards
from offbench.report.qerror import run_qerror
from offbench.report.site import build_site
from offbench.report.submit import check_committed_sweep, check_sweep_like_for_like
from offbench.runs import can_resume, run_path
from offbench.sweep import driver
from offbench.sweep.costs import estimate
from offbench.sweep.local import LocalBackend
from offbench.sweep.protocol import cells_of, grid_points, load_protocol
from offbench.sweep.view import SweepView
from offbench.train import parse_seeds
from offbench.train.loggers import resolve_loggers
from offbench.train.seeds import available_cores

_BACKENDS = ("local", "ray")


def _csv(text: str | None, flag: str = "--algos") -> list[str] | None:
    """A comma list, or None when the flag is not given (the protocol file's list)."""
    if text is None:
        return None
    names = [x.strip() for x in text.split(",") if x.strip()]
    if not names:  # `--algos ""` would silently mean every algorithm of the file
        fail(f"{flag} {text!r} names nothing; give at least one, or leave {flag} out for "
             "the protocol file's list")
    return names


@app.command("sweep")
def sweep_cmd(
    protocol: Annotated[str, typer.Option("--protocol", help="The sweep's protocol file "
                                          "(TOML), e.g. leaderboards/protocol.toml.")],
    algos: Annotated[str | None, typer.Option("--algos", help="Only these algorithms "
                                              "(comma-separated).")] = None,
    datasets: Annotated[str | None, typer.Option("--datasets", help="Only these datasets "
                                                 "(comma-separated ids).")] = None,
    seeds: Annotated[str | None, typer.Option("--seeds", help="These seeds: 0-4, 0,2,5.")] = None,
    steps: Annotated[int | None, typer.Option("--steps", help="Updates per run (over the "
                                              "file's num_updates).")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="key=value over every cell that has the option (repeatable).")] = None,
    backend: Annotated[str, typer.Option("--backend", help="local (worker processes on this "
                                         "machine) or ray (a Ray cluster).")] = "local",
    address: Annotated[str | None, typer.Option("--address", help="Ray: auto or "
                                                "ray://HOST:PORT (default: a local Ray "
                                                "instance).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="Cells at once (default: "
                                                "the cores).")] = None,
    retries: Annotated[int, typer.Option("--retries", help="Attempts after a cell's first "
                                         "failure.")] = 2,
    logger: Annotated[str | None, typer.Option("--logger", help="Loggers besides the JSONL "
                                               "files, e.g. tensorboard (each run's tb/, "
                                               "written back with its run files).")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan (cells, "
                                          "seed-updates, estimated wall time); train "
                                          "nothing.")] = False,
    no_tables: Annotated[bool, typer.Option("--no-tables", help="Skip the leaderboard and "
                                            "Q-error tables and the website after the "
                                            "cells.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live view.")] = False,
    allow_import: Annotated[bool, typer.Option("--allow-import", help="Let the protocol file "
                                               "name algorithms as package.module:Class, "
                                               "which imports (runs) that module; only for a "
                                               "file you trust.")] = False,
) -> None:
    """Train every cell (algorithm x dataset x seed group x grid point) a protocol file
    names, into its runs folder, then build its leaderboard and Q-error tables and the
    website, as `offbench leaderboard build` does.

    Complete runs are kept, interrupted ones resumed; a failed cell is retried
    and never stops the others. Rerunning a finished sweep trains nothing.

    Example: offbench sweep --protocol leaderboards/protocol.toml --dry-run
    """
    _check_flags(logger, backend, retries, workers)
    proto = load_protocol(protocol, _overrides(algos, datasets, seeds, steps, set_),
                          allow_import=allow_import)
    cells = _checked_cells(proto, no_tables, dry_run)  # refusals first: nothing written before
    states = driver.plan(cells, proto.runs)
    if dry_run:
        _show_plan(_estimate(states, proto.runs, _slots(backend, workers)), json_out)
        return
    with SweepView(quiet or json_out) as view:
        result = driver.run_plan(states, proto.runs, lambda: _backend(backend, workers, address),
                                 retries=retries, on_change=view.update, logger=logger)
    _finish(proto, result, tables=not no_tables, only_named=datasets is not None,
            json_out=json_out)


def _check_flags(logger: str | None, backend: str, retries: int, workers: int | None) -> None:
    """The flags a protocol file does not check: refused before the file is read."""
    resolve_loggers(logger)  # an unknown name or a missing package: one line, before any cell
    if backend not in _BACKENDS:
        fail(f"--backend {backend!r}: choose one of {', '.join(_BACKENDS)}")
    if retries < 0 or (workers is not None and workers < 1):
        fail("--retries must be 0 or more and --workers 1 or more")


def _overrides(algos: str | None, datasets: str | None, seeds: str | None, steps: int | None,
               set_: list[str] | None) -> dict[str, Any]:
    """What the flags put over the protocol file (None: the file's own)."""
    return {"algos": _csv(algos), "datasets": _csv(datasets, "--datasets"),
            "seeds": parse_seeds(seeds) if seeds is not None else None, "num_updates": steps,
            "sets": parse_sets(set_ or [])}


def _finish(proto, result: dict[str, Any], *, tables: bool, only_named: bool,
            json_out: bool) -> None:
    """After the cells: the tables (when every cell trained), the report, the exit code."""
    failed = result["counts"]["failed"]
    if not failed and tables and proto.tables is not None:
        result["tables"] = _build_tables(proto, only_named)
    if json_out:
        print_json(result)
    else:
        _summary(result)
    if "tables" in result:
        exit_if_excluded(result["tables"]["excluded"],
                         f"in {result['tables']['out']}/README.md"
                         + (" and the JSON's tables.excluded" if json_out else " and above"))
    if failed:
        first = next(c for c in result["cells"] if c["status"] == "failed")
        fail(f"{failed} cell(s) failed after {first['attempts']} attempts, e.g. "
             f"{first['key']}: {first['error']}; fix it and rerun the same command "
             "(finished cells are kept)", code=1)


def _checked_cells(proto, no_tables: bool, dry_run: bool) -> list:
    """The cells, once nothing they would train can be refused later: not into the
    committed runs unless the committed protocol, not beside runs of another protocol,
    not with tables into a folder that is not offbench's."""
    check_committed_sweep(proto)
    cells = cells_of(proto)
    if not no_tables:
        check_sweep_like_for_like(proto, cells)
        _check_tables_folder(proto, dry_run)
    return cells


def _estimate(states, runs, slots: int, records: list | None = None) -> dict[str, Any]:
    """The plan with its wall time, calibrated on local workers (``costs``)."""
    return estimate(states, runs, slots, lambda: _backend("local", slots, None), records)


def _slots(backend: str, workers: int | None) -> int:
    return workers or available_cores()


def _backend(name: str, workers: int | None, address: str | None):
    if name == "ray":
        try:
            from offbench.sweep.ray import RayBackend  # lazy: optional extra offbench[ray]
        except ImportError as exc:
            fail(f"the ray backend needs Ray ({exc}); pip install 'offbench[ray]'")
        return RayBackend(workers=workers, address=address)

    return LocalBackend(workers)


def _build_tables(proto, only_named: bool) -> dict[str, Any]:
    """What ``offbench qerror`` and ``offbench leaderboard build`` do, on the sweep's
    runs (nothing is trained here: the cells did that). Grid points keep their own
    runs folders (``<runs>@key=value``); the tables read the main one."""
    if proto.committed:
        mark_committed(proto.tables)
    qerror, kept, q_excluded = [], [], []
    for did in proto.datasets:
        group = proto.group_of(did)
        q_algos = [a for a in proto.algos if spec(a).has_q_values]
        if not (group and group.qerror and q_algos):
            continue
        settings: dict[str, Any] = {}
        for algo in q_algos:
            settings.update(proto.settings_for(algo, did))
        if len(grid_points(settings)) > 1:
            continue  # a grid's points are separate runs folders, not one Q-error table
        if not _have_checkpoints(proto, q_algos, did):
            kept.append(did)  # committed runs keep no checkpoint: their table stays as it is
            continue
        doc = run_qerror(q_algos, list(proto.seeds), dataset_id=did, runs_dir=proto.runs,
                         out=proto.tables, overrides=settings, train=False, quiet=True)
        q_excluded += doc["excluded"]
        qerror.append(did)
    built = build_leaderboards(proto.runs, proto.tables, window=proto.window,
                               datasets=list(proto.datasets) if only_named else None,
                               score=proto.score)
    site = build_site(proto.runs, built["out"], window=proto.window)  # as leaderboard build
    return {"out": str(proto.tables), "qerror": qerror, "qerror_kept": kept,
            "leaderboards": built["datasets"], "written": len(built["written"]),
            "site": site["index"], "excluded": built["excluded"] + [
                e for e in q_excluded if e["path"] not in {b["path"] for b in built["excluded"]}]}


def _check_tables_folder(proto, dry_run: bool) -> None:
    """Before any cell: the tables folder must be offbench's (see
    ``offbench.report.folders``), besides the protocol file and runs folders it may
    hold; a real run marks it now, so the table step after the cells finds it so."""
    if proto.tables is None:
        return
    keep = [proto.path, proto.runs, *proto.runs.parent.glob(f"{proto.runs.name}@*")]
    flag = f"the tables folder of {proto.path},"
    (check_owned if dry_run else claim_folder)(proto.tables, keep, flag)


def _have_checkpoints(proto, algos: list[str], dataset_id: str) -> bool:
    """Q errors need each run's final weights; runs from a clean clone have none."""
    return all(can_resume(run_path(proto.runs, dataset_id, a, s))
               for a in algos for s in proto.seeds)


def _show_plan(plan: dict[str, Any], json_out: bool) -> None:
    if json_out:
        print_json(plan)
        return
    rows = [(c["algo"], c["dataset"], c["grid"] or "", c["seeds_text"], c["seed_updates"],
             "to run" if c["status"] == "queued" else "complete, kept") for c in plan["cells"]]
    console.print(fitted_table(
        f"sweep plan: {plan['cells_to_run']} cell(s) to run, {plan['cells_complete']} already "
        "complete", ("algorithm", "dataset", "grid point", "seeds", "seed-updates", "status"),
        rows, whole=("algorithm", "dataset", "grid point"), drop=("seed-updates",),
        right=("seed-updates",)))
    for algo, r in plan["rates"].items():
        console.print(Text(f"rate {algo}: {r['seed_updates_per_s']:.0f} seed-updates/s "
                           f"(from {r['source']})"))
    console.print(Text(f"total: {plan['seed_updates']} seed-updates on {plan['workers']} "
                       f"worker(s); estimated wall time {plan['estimated_wall_s']:.0f} s"))


def _summary(result: dict[str, Any]) -> None:
    counts = result["counts"]
    if result["nothing_to_do"]:
        console.print(Text(f"nothing to do: all {counts['complete']} cell(s) are complete in "
                           f"{result['runs']}"))
    else:
        rate = result["seed_updates_per_s"]
        console.print(Text(
            f"sweep: {counts['done']} cell(s) trained, {counts['complete']} already complete, "
            f"{counts['failed']} failed; {result['seed_updates']} seed-updates in "
            f"{result['wall_s']:.0f} s ({'-' if rate is None else f'{rate:.0f}'} "
            f"seed-updates/s) into {result['runs']}"))
    for c in result["cells"]:
        if c["status"] == "failed":
            err_console.print(Text(f"failed: {c['key']} after {c['attempts']} attempt(s): "
                                   f"{c['error']}", style="red"), soft_wrap=True)
    tables = result.get("tables")
    if tables:
        console.print(Text(f"tables: {len(tables['leaderboards'])} leaderboard(s)"
                           + (f", Q error on {', '.join(tables['qerror'])}" if tables["qerror"]
                              else "") + f" into {tables['out']}/; website {tables['site']}"))
        if tables["qerror_kept"]:
            console.print(Text(f"Q-error tables kept as they were (runs without checkpoints): "
                               f"{', '.join(tables['qerror_kept'])}"))
        for e in tables["excluded"]:
            console.print(Text(f"excluded {e['path']}: {e['reason']}"))
