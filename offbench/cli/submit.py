"""`offbench submit`: a new method's row beside the committed leaderboard, in your folder."""

from __future__ import annotations

from typing import Annotated, Any

import typer
from rich.text import Text

from offbench.cli import app
from offbench.cli._common import console, fail, print_json
from offbench.cli.eval import parse_sets
from offbench.cli.sweep import _csv, _estimate, _slots
from offbench.report.submit import build_board, copy_baselines, plan_submission
from offbench.sweep import driver
from offbench.sweep.local import LocalBackend
from offbench.sweep.view import SweepView
from offbench.train import parse_seeds

COMMITTED = "leaderboards/protocol.toml"


@app.command("submit")
def submit_cmd(
    algo: Annotated[str, typer.Option("--algo", help="The method: a plug-in's name (see "
                                      "`offbench eval --help`) or package.module:Class.")],
    datasets: Annotated[str | None, typer.Option("--datasets", help="Only these of the "
                                                 "protocol's datasets (comma-separated "
                                                 "ids; default: all).")] = None,
    seeds: Annotated[str | None, typer.Option("--seeds", help="Only these of the protocol's "
                                              "seeds: 0-1, 0,2 (default: all).")] = None,
    out: Annotated[str | None, typer.Option("--out", help="Your folder: runs in OUT/runs, the "
                                            "leaderboard in OUT/leaderboard (default: "
                                            "runs/submit/ALGO).")] = None,
    protocol: Annotated[str, typer.Option("--protocol", help="The protocol file whose runs "
                                          "are the baselines.")] = COMMITTED,
    steps: Annotated[int | None, typer.Option("--steps", help="Train this many updates "
                                              "instead of the protocol's: a quick look, "
                                              "labelled not like for like.")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="key=value: one of the method's own options (repeatable); the "
        "protocol fixes the run's budget and evaluation.")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="Cells at once (default: "
                                                "the cores).")] = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan and its "
                                          "estimated wall time; train nothing.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No live view.")] = False,
) -> None:
    """Train a new method under a protocol file's settings (the committed one by
    default: budget, evaluation, seeds, per-dataset groups) into your own folder, never
    into leaderboards/, then build a leaderboard there that puts its row beside the
    committed baselines, like for like per dataset. A subset of datasets or seeds is
    allowed and said in every table.

    Example: offbench submit --algo ddqn --datasets offbench/cartpole/random-v0 --seeds 0-1
    """
    if workers is not None and workers < 1:
        fail("--workers must be 1 or more")
    sub = plan_submission(algo, protocol, out, _csv(datasets),
                          parse_seeds(seeds) if seeds else None, steps, parse_sets(set_ or []))
    states = driver.plan(list(sub.cells), sub.runs)
    plan = _estimate(states, sub.runs, _slots("local", workers),
                     [{**r.summary, **r.protocol} for r in sub.baselines.runs])
    if not json_out:
        console.print(Text(f"submit {sub.label}"))
        console.print(Text(_plan_line(plan)))
    if dry_run:
        if json_out:
            print_json({"label": sub.label, "plan": plan})
        return
    result = _train(states, sub.runs, workers, quiet or json_out)
    failed = result["counts"]["failed"]
    if failed:
        first = next(c for c in result["cells"] if c["status"] == "failed")
        fail(f"{failed} cell(s) failed, e.g. {first['key']}: {first['error']}; fix it and "
             "rerun the same command (finished cells are kept)", code=1)
    copy_baselines(sub, sub.baselines)
    board = build_board(sub)
    if json_out:
        print_json({"label": sub.label, "estimate": plan, "sweep": result, "board": board})
        return
    console.print(Text(
        f"trained {result['seed_updates']} seed-updates in {result['wall_s']:.0f} s "
        f"(estimated {plan['estimated_wall_s']:.0f} s) into {sub.runs}"))
    console.print(Text(f"leaderboard: {board['out']}/README.md; website {board['site']} "
                       f"(offbench leaderboard serve --dir {board['out']})"))


def _plan_line(plan: dict[str, Any]) -> str:
    return (f"plan: {plan['cells_to_run']} cell(s) to run, {plan['cells_complete']} already "
            f"complete; {plan['seed_updates']} seed-updates on {plan['workers']} worker(s); "
            f"estimated wall time {plan['estimated_wall_s']:.0f} s")


def _train(states, runs, workers: int | None, quiet: bool) -> dict[str, Any]:
    with SweepView(quiet) as view:
        return driver.run_plan(states, runs, lambda: LocalBackend(workers),
                               on_change=view.update)
