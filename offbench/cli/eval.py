"""`offbench eval`: train an agent offline on a dataset, one run per seed, and summarize."""

from __future__ import annotations

import shlex
import statistics
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table
from rich.text import Text

from offbench.agents import ALGOS, config_class, config_options, get_algo
from offbench.agents.config import AgentConfig
from offbench.cli import app
from offbench.cli._common import console, err_console, fail, print_json
from offbench.data.store import dataset_dir
from offbench.errors import DamagedDataError, OffbenchError
from offbench.runs import (
    CHECKPOINT,
    CONFIG,
    EVALS,
    METRICS,
    SUMMARY,
    is_complete,
    read_json,
    resume_point,
    run_path,
)
from offbench.train import DEFAULT_DATASET, TrainRequest, parse_seeds, run_seeds
from offbench.train.protocol import RunProtocol

_DEFAULTS = RunProtocol()
_SHARED = "; ".join(f"{o['name']}: {o['help']}" for o in config_options(AgentConfig))


def parse_sets(pairs: list[str]) -> dict[str, str]:
    """``["lr=1e-3", ...]`` -> ``{"lr": "1e-3"}``; values are typed later by the config."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            fail(f"--set {pair!r}: expected key=value, e.g. --set lr=1e-3")
        out[key.strip()] = value
    return out


def _on_off(flag: str, value: str | None) -> bool | None:
    if value is None:
        return None
    low = value.strip().lower()
    if low not in ("on", "off"):
        fail(f"{flag} {value!r}: expected on or off")
    return low == "on"


def _fmt(x, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def _mean_std(values: list[float]) -> str:
    if not values:
        return "-"
    std = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{statistics.fmean(values):.1f} ± {std:.1f}"


def _list_options(algo: str) -> None:
    table = Table(title=f"options of {algo} (--set key=value)")
    for col in ("option", "default", "help"):
        table.add_column(col)
    for o in config_options(config_class(get_algo(algo))):
        default = o["default"]
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else str(default)
        extra = f" (one of: {', '.join(o['choices'])})" if o["choices"] else ""
        extra += f" ({o['bounds']})" if o["bounds"] else ""
        table.add_row(o["name"], shown, o["help"] + extra)
    console.print(table)


_Count = int | None
_Workers = Annotated[_Count, typer.Option(
    "--workers", help="Worker processes (one torch thread each) to spread the seeds over "
    "(default: one per CPU core when the budget is large enough to pay for their start-up, "
    "else 1).")]
_StackSeeds = Annotated[str | None, typer.Option(
    "--stack-seeds", help="on: train each worker's seeds as one stacked model; off: one model "
    "per seed. Either way a seed's numbers are the same (default: on for agents that can "
    "stack).")]
_Sets = Annotated[list[str] | None, typer.Option(
    "--set", help=f"Agent option key=value (repeatable). Shared: {_SHARED}. Per-algorithm "
    "options: --list-options.")]
_Steps = Annotated[_Count, typer.Option(
    "--steps", help=f"Gradient updates per run (num_updates; default {_DEFAULTS.num_updates}).")]
_EvalEvery = Annotated[_Count, typer.Option(
    "--eval-every", help=f"Evaluate and checkpoint every K updates (default "
    f"{_DEFAULTS.eval_every}).")]
_Precision = Annotated[str | None, typer.Option(
    "--precision", help="fp32, or bf16: mixed precision (bfloat16 matrix products under "
    "torch.autocast), for CPUs with AVX512-BF16 or AMX; recorded in the run protocol "
    "(default fp32).")]
_Device = Annotated[str | None, typer.Option(
    "--device", help="torch device: cpu, cuda, cuda:1 or mps (the agent option device; on a "
    "GPU one process trains every seed stacked). Default cpu.")]
_Split = Annotated[str | None, typer.Option(
    "--split", help="all, or train: train only on the training episodes of the dataset's "
    "validation split (held-out share --set split_fraction=0.1, --set split_seed=0), so "
    "`offbench ope` can score the policies on episodes they never saw; recorded in the run "
    "protocol (default all).")]
_Loggers = Annotated[list[str] | None, typer.Option(
    "--logger", help="Also log each seed's metrics and evaluations to: tensorboard (event "
    "files in <run>/tb/; pip install 'offbench\\[tensorboard]'), or a registered logger. "
    f"Repeatable or a comma list; {METRICS} and {EVALS} are always written.")]
_EvalEpisodes = Annotated[_Count, typer.Option(
    "--eval-episodes", help=f"Greedy episodes per evaluation (default "
    f"{_DEFAULTS.eval_episodes}).")]


@app.command("eval")
def eval_cmd(
    algo: Annotated[str, typer.Option("--algo", help=f"Algorithm: {', '.join(ALGOS)}, a plugin "
                                      "name, or package.module:Class for your own agent.")],
    dataset: Annotated[str, typer.Option("--dataset", help="Dataset id to train on (default: "
                                         "the embedded CartPole dataset).")] = DEFAULT_DATASET,
    seeds: Annotated[str, typer.Option("--seeds", help="Seeds, one run each: 0-4, 0,2,5 or "
                                       "1-3,7.")] = "0-4",
    steps: _Steps = None,
    eval_every: _EvalEvery = None,
    eval_episodes: _EvalEpisodes = None,
    precision: _Precision = None,
    device: _Device = None,
    split: _Split = None,
    out: Annotated[str, typer.Option("--out", help="Folder for run directories.")] = "runs",
    resume: Annotated[bool, typer.Option("--resume", help="Continue interrupted runs from "
                                         "their last checkpoint.")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace existing runs of the "
                                            "same seeds.")] = False,
    set_: _Sets = None,
    list_options: Annotated[bool, typer.Option("--list-options", help="Print the algorithm's "
                                               "options and exit.")] = False,
    workers: _Workers = None,
    stack_seeds: _StackSeeds = None,
    logger: _Loggers = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summaries as JSON.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")] = False,
) -> None:
    """Train offline, evaluate periodically, write one run directory per seed, print a table.

    Example: offbench eval --algo diql --seeds 0-4
    """
    if list_options:
        _list_options(algo)
        return
    overrides = parse_sets(set_ or [])
    for key, value in (("num_updates", steps), ("eval_every", eval_every),
                       ("eval_episodes", eval_episodes), ("precision", precision),
                       ("device", device), ("split", split)):
        if value is not None:
            overrides[key] = value
    seed_list = parse_seeds(seeds)
    stack = _on_off("--stack-seeds", stack_seeds)
    request = TrainRequest.build(algo, dataset, seed_list, out, overrides, resume=resume,
                                 overwrite=overwrite, quiet=quiet or json_out,
                                 workers=workers, stack_seeds=stack, logger=logger)
    try:
        summaries = run_seeds(request)
    except KeyboardInterrupt:
        again = ["--algo", algo, "--dataset", dataset, "--seeds", seeds, "--out", out,
                 *_given(steps=steps, eval_every=eval_every, eval_episodes=eval_episodes,
                         precision=precision, device=device, split=split, workers=workers,
                         stack_seeds=stack_seeds),
                 *[x for pair in set_ or [] for x in ("--set", pair)],
                 *[x for name in logger or [] for x in ("--logger", name)], "--resume"]
        _interrupted(algo, dataset, seed_list, out, again)
    _show(algo, summaries, out, json_out)


def _given(**flags) -> list[str]:
    return [x for name, v in flags.items() if v is not None
            for x in (f"--{name.replace('_', '-')}", str(v))]


def _interrupted(algo: str, dataset: str, seeds: list[int], out: str, again: list[str]) -> None:
    """Ctrl-C: one line naming the resumable runs and the exact command that finishes them."""
    where, points = run_path(out, dataset, algo, 0).parent, []
    for seed in seeds:
        run_dir = run_path(out, dataset, algo, seed)
        try:
            point = resume_point(run_dir)
        except OffbenchError:
            point = None
        if not is_complete(run_dir):
            points.append(f"seed{seed} at update {point[0] if point else 0}")
    err_console.print(Text(
        f"interrupted: {len(points)} runs resumable in {where} ({', '.join(points)}); "
        f"continue with: offbench eval {shlex.join(again)}"), soft_wrap=True)
    raise typer.Exit(130)


def _show(algo: str, summaries: list[dict], out: str, json_out: bool) -> None:
    finals = [s["final_return"] for s in summaries]
    norms = [s["final_normalized"] for s in summaries if s["final_normalized"] is not None]
    if json_out:
        print_json({
            "algo": algo, "dataset": summaries[0]["dataset_id"], "runs": summaries,
            "mean_final_return": statistics.fmean(finals),
            "mean_final_normalized": statistics.fmean(norms) if norms else None,
            "score_note": summaries[0]["score_note"],
        })
        return
    kept = [s for s in summaries if s.get("already_complete")]
    if kept:
        console.print(Text(
            f"{len(kept)} of {len(summaries)} runs were already complete in "
            f"{Path(kept[0]['run_dir']).parent} and were kept, not retrained; to train them "
            "again add --overwrite."))
    console.print(_table(algo, summaries, finals, norms))
    if summaries[0]["score_note"]:
        console.print(f"[yellow]{summaries[0]['score_note']}[/] (the dataset has no "
                      "ref_min_score / ref_max_score)")
    _guide(algo, summaries, out)


def _table(algo: str, summaries: list[dict], finals: list[float], norms: list[float]) -> Table:
    table = Table(title=f"{algo} on {summaries[0]['dataset_id']}, final evaluation of "
                        f"{len(summaries)} seed(s)")
    for col in ("seed", "return", "normalized", "seed-updates/s", "stack", "wall s"):
        table.add_column(col, justify="left" if col == "seed" else "right", no_wrap=True)
    for s in summaries:
        table.add_row(str(s["seed"]), _fmt(s["final_return"]), _fmt(s["final_normalized"]),
                      _fmt(s.get("seed_updates_per_s"), ".0f"), str(s.get("stacked_seeds", 1)),
                      _fmt(s["wall_time_s"]))
    if len(summaries) > 1:
        table.add_section()
        table.add_row("mean ± std", _mean_std(finals),
                      _mean_std(norms) if norms else "-", "", "", "")
    return table


def _guide(algo: str, summaries: list[dict], out: str) -> None:
    """What the numbers mean, where things are, and what to run next."""
    run_dir = Path(summaries[0]["run_dir"])
    try:
        ds = read_json(run_dir / CONFIG)["dataset"]
    except (DamagedDataError, KeyError):
        ds = {}
    lines = [f"runs: {run_dir.parent}/seed<k>/ ({SUMMARY}, {EVALS}, {METRICS}, "
             f"{CHECKPOINT})"]
    if ds.get("ref_min_score") is not None and summaries[0]["final_normalized"] is not None:
        lines.append(f"normalized score: 0 = the dataset's random reference (ref_min_score "
                     f"{ds['ref_min_score']:g}), 100 = its expert reference (ref_max_score "
                     f"{ds['ref_max_score']:g})")
    lines.append("seed-updates/s: gradient updates summed over the seeds trained together, "
                 "per second of training")
    installed = dataset_dir(summaries[0]["dataset_id"])
    lines.append(f"dataset {summaries[0]['dataset_id']}: "
                 f"{installed if installed.exists() else 'built in memory, not installed'}")
    other = "cql" if algo != "cql" else "iql"
    lines += ["next:", f"  offbench compare --algos {algo},{other} --runs {out}   "
              f"(after `offbench eval --algo {other} --out {out}`)",
              f"  offbench leaderboard build --runs {out}   (tables into {out}/leaderboard/)"]
    for line in lines:
        console.print(Text(line), soft_wrap=True)
