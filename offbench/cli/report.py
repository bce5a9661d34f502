"""`offbench leaderboard build|pack|serve`, `offbench compare`, `offbench qerror`: runs -> tables,
figures and the website."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from offbench.cli import app
from offbench.cli._common import console, exit_if_excluded, print_json
from offbench.cli.eval import parse_sets
from offbench.report import GRID_DATASET
from offbench.report.compare import compare, render_markdown
from offbench.report.compare import run_missing as train_missing
from offbench.report.leaderboard import build_leaderboards
from offbench.report.packing import pack_runs
from offbench.report.qerror import DEFAULT_ALGOS, qerror_basename, run_qerror
from offbench.report.site import build_site
from offbench.report.site.server import default_site, make_server, site_folder, url_of
from offbench.runs import CHECKPOINT
from offbench.train import DEFAULT_RUNS, parse_seeds

leaderboard_app = typer.Typer(
    help=f"Build leaderboard tables, learning curves and the website from recorded runs "
    f"(default: {DEFAULT_RUNS}/ into {DEFAULT_RUNS}/leaderboard/), and serve the website.",
    no_args_is_help=True,
)
RUNS_HELP = (f"Folder of run directories, as `offbench eval` writes them (default "
             f"{DEFAULT_RUNS}/; the committed leaderboards/runs is read, never trained into).")
OUT_HELP = ("Folder for the tables and figures (default: <runs>/leaderboard). The committed "
            "leaderboards/ is written only when named here.")
MIXED_HELP = ("Allow runs of different protocols (updates, evaluation cadence and episodes, "
              "precision, data) side by side; the output says which differ.")
app.add_typer(leaderboard_app, name="leaderboard")


def _split(values: list[str] | None) -> list[str]:
    """`--algos a,b --algos c` -> [a, b, c] (order kept, duplicates dropped)."""
    names = [x.strip() for v in values or [] for x in v.split(",") if x.strip()]
    return list(dict.fromkeys(names))


def _overrides(set_: list[str] | None, steps: int | None, eval_every: int | None,
               eval_episodes: int | None) -> dict[str, str | int]:
    out: dict[str, str | int] = dict(parse_sets(set_ or []))
    for key, value in (("num_updates", steps), ("eval_every", eval_every),
                       ("eval_episodes", eval_episodes)):
        if value is not None:
            out[key] = value
    return out


def _f(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _pm(mean: float | None, std: float | None, nd: int = 2) -> str:
    if mean is None:
        return "-"
    return f"{mean:.{nd}f}" if std is None else f"{mean:.{nd}f} ± {std:.{nd}f}"


@leaderboard_app.command("build")
def build_cmd(
    runs: Annotated[str, typer.Option("--runs", help=RUNS_HELP)] = DEFAULT_RUNS,
    out: Annotated[str | None, typer.Option("--out", help=OUT_HELP)] = None,
    datasets: Annotated[list[str] | None, typer.Option(
        "--datasets", help="Rebuild only these datasets' files (comma-separated ids, or "
        "repeatable); the README summary is always rebuilt.")] = None,
    window: Annotated[int, typer.Option("--window", help="Evaluations in the curves' centred "
                                        "moving average (it shrinks at both ends, so a "
                                        "curve ends at the final evaluation).")] = 5,
    reps: Annotated[int, typer.Option("--reps", help="Bootstrap resamples for CIs "
                                      "(100 to 100000).")] = 2000,
    no_curves: Annotated[bool, typer.Option("--no-curves", help="Skip the PNG figures.")] = False,
    allow_mixed: Annotated[bool, typer.Option("--allow-mixed", help=MIXED_HELP)] = False,
    no_site: Annotated[bool, typer.Option("--no-site", help="Skip the website (<out>/site/)."
                                          )] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print what was written as JSON.")] = False,
    score: Annotated[str | None, typer.Option(
        "--score", help="Protocol v2's headline score: last (the last evaluation) or last3 "
        "(the mean of the last 3); its tables also list every rule, the best and the final "
        "evaluation per seed. Default: the rule of the tables in --out (v1's tables where "
        "they have none).")] = None,
) -> None:
    """Rebuild per-dataset tables (.md/.csv/.json), curves (.png), README.md
    and the website <out>/site/ (open site/index.html, or `offbench
    leaderboard serve`).

    Incomplete runs and runs on another version of a dataset (sha256
    differs from the catalog) are left out and listed. A dataset whose
    runs differ in protocol is refused unless --allow-mixed.

    Examples: `offbench leaderboard build` (runs/ into runs/leaderboard/);
    `offbench leaderboard build --runs leaderboards/runs --out my-board`
    (the committed runs, your tables elsewhere).
    """
    result = build_leaderboards(runs, out, datasets=_split(datasets) or None, window=window, reps=reps,
                                curves=not no_curves, allow_mixed=allow_mixed, score=score)
    if not no_site:
        result["site"] = build_site(runs, result["out"], window=window, reps=reps)
    if json_out:
        print_json(result)
        exit_if_excluded(result["excluded"], 'in the JSON\'s "excluded"')
        return
    console.print(f"built {len(result['datasets'])} leaderboard(s) from {result['included']} "
                  f"run(s) into {result['out']}/ ({len(result['written'])} files)",
                  highlight=False)
    if "site" in result:
        site = result["site"]
        console.print(f"website: {site['index']} ({site['pages']} pages, "
                      f"{site['bytes'] / 1e6:.1f} MB); open it, or `offbench leaderboard "
                      f"serve --dir {site['site']}`", highlight=False)
    for did, how in result["mixed_protocols"].items():
        console.print(f"[yellow]mixed protocols[/] on {did} (--allow-mixed): {how}",
                      highlight=False)
    for e in result["excluded"]:
        console.print(f"[yellow]excluded[/] {e['path']}: {e['reason']}", highlight=False)
    exit_if_excluded(result["excluded"], f"above and in {result['out']}/README.md")


@leaderboard_app.command("pack")
def pack_cmd(
    runs: Annotated[str, typer.Option("--runs", help="The runs folder whose dataset folders "
                                      "to pack.")] = DEFAULT_RUNS,
    drop_checkpoints: Annotated[bool, typer.Option(
        "--drop-checkpoints", help=f"Delete the runs' {CHECKPOINT} files (an archive keeps "
        "none; qerror needs them, so run it first).")] = False,
    keep_weights: Annotated[bool, typer.Option(
        "--keep-weights", help=f"Replace each run's {CHECKPOINT} by its final networks "
        "only (no optimizer state: about a quarter of the size), which the archive keeps "
        "for `offbench ope` and load_agent; a packed run cannot be resumed.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print what was written as JSON.")] = False,
) -> None:
    """Pack each dataset's run folders into one archive, <runs>/<dataset>.tar.gz,
    recorded in <runs>/index.json, and remove the folders.

    Every reader (leaderboard build, compare, qerror, sweep) reads archives
    as it reads folders; rebuilt tables are byte for byte the same. New run
    folders beside an archive are merged into it; a run in both, an
    incomplete run, a symlink or a stray file refuses the whole command.
    The same runs always pack to the same bytes.

    Example: `offbench leaderboard pack --runs leaderboards/runs`.
    """
    result = pack_runs(runs, drop_checkpoints=drop_checkpoints, keep_weights=keep_weights)
    if json_out:
        print_json(result)
        return
    for w in result["written"]:
        console.print(f"packed {w['new_runs']} run(s) into {w['archive']} ({w['runs']} runs, "
                      f"{w['bytes'] / 1e3:.0f} kB)", highlight=False)
    dropped = sum(len(w["dropped"]) for w in result["written"])
    if dropped:
        console.print(f"deleted {dropped} checkpoint(s) (--drop-checkpoints)", highlight=False)
    what = (f"packed {result['packed_runs']} run(s)" if result["written"]
            else "nothing new to pack")
    console.print(f"{what}; {result['runs']} holds {result['archives']} archive(s) "
                  f"({result['bytes'] / 1e6:.1f} MB), listed in {result['index']}",
                  highlight=False)


@leaderboard_app.command("serve")
def serve_cmd(
    port: Annotated[int, typer.Option("--port", help="Port (0: any free one).")] = 8000,
    dir_: Annotated[str | None, typer.Option(
        "--dir", help=f"The site folder, or a leaderboard folder holding site/ (default: "
        f"{DEFAULT_RUNS}/leaderboard, else the committed leaderboards/site of a "
        "checkout).")] = None,
    host: Annotated[str, typer.Option("--host", help="Address to listen on (default "
                                      "127.0.0.1: this machine only); requests must name "
                                      "it in their Host header.")] = "127.0.0.1",
) -> None:
    """Serve the leaderboard website on 127.0.0.1 and print its URL (Ctrl-C stops).

    Only regular files inside the folder are served (a symlink leaving it is a
    404), and only to requests whose Host header names the address served
    (127.0.0.1 or localhost with the port), so no other web page can read it.

    Example: `offbench leaderboard serve` (runs/leaderboard/site/, or in a
    fresh clone the committed leaderboards/site/);
    `offbench leaderboard serve --dir my-board --port 8080`.
    """
    if dir_ is None:
        folder, note = default_site(f"{DEFAULT_RUNS}/leaderboard")
        if note:
            console.print(note, highlight=False)
    else:
        folder = site_folder(dir_)
    server = make_server(folder, port, host=host)
    console.print(f"serving {folder} at {url_of(server)} (Ctrl-C to stop)", highlight=False)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()


@app.command("compare")
def compare_cmd(
    algos: Annotated[str, typer.Option("--algos", help="Comma-separated algorithms, e.g. "
                                       "diql,iql or mypkg.mod:MyAgent,diql (every pair, in this order).")],
    datasets: Annotated[list[str] | None, typer.Option(
        "--datasets", help="Dataset ids (comma-separated, or repeatable; default: every "
        "dataset with runs; required with --run-missing).")] = None,
    runs: Annotated[str, typer.Option("--runs", help=RUNS_HELP)] = DEFAULT_RUNS,
    run_missing: Annotated[bool, typer.Option(
        "--run-missing", help="Train missing algorithm x dataset x seed runs first, with the "
        "protocol of the runs they are compared with (needs --datasets: the datasets to "
        "train on).")] = False,
    seeds: Annotated[str, typer.Option("--seeds", help="Seeds for --run-missing: 0-4, 0,2,5.")] = "0-4",
    steps: Annotated[int | None, typer.Option("--steps", help="Updates per run for "
                                              "--run-missing (default: the compared runs', "
                                              "else 5000).")] = None,
    eval_every: Annotated[int | None, typer.Option(
        "--eval-every", help="For --run-missing (default: the compared runs').")] = None,
    eval_episodes: Annotated[int | None, typer.Option(
        "--eval-episodes", help="For --run-missing (default: the compared runs').")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Agent option key=value for --run-missing (repeatable).")] = None,
    allow_mixed: Annotated[bool, typer.Option("--allow-mixed", help=MIXED_HELP)] = False,
    markdown: Annotated[bool, typer.Option("--markdown", help="Print Markdown tables.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the comparison as JSON.")] = False,
) -> None:
    """Side-by-side final scores with IQM CIs, P(A beats B) and the CI of the difference.

    Runs of different protocols on one dataset are refused unless
    --allow-mixed.

    Example: `offbench compare --algos diql,iql,dql --datasets
    offbench/cartpole/dqlrnd-v0` (your runs in runs/); add
    `--runs leaderboards/runs` to compare the committed runs.
    """
    # Not _split: a repeated name is refused (check_algos), not silently dropped.
    names = [x.strip() for x in algos.split(",") if x.strip()]
    dataset_ids = _split(datasets) or None
    if run_missing:
        train_missing(runs, names, dataset_ids or [], parse_seeds(seeds),
                      _overrides(set_, steps, eval_every, eval_episodes), quiet=json_out,
                      allow_mixed=allow_mixed)
    doc = compare(runs, names, dataset_ids, allow_mixed=allow_mixed)
    excluded = [e for d in doc["datasets"] for e in d["excluded"]]
    if json_out:
        print_json(doc)
        exit_if_excluded(excluded, 'in the JSON\'s "excluded" per dataset')
        return
    if markdown:
        typer.echo(render_markdown(doc), nl=False)
    else:
        _print_compare(doc)
    exit_if_excluded(excluded, "above")


def _print_compare(doc: dict) -> None:
    """The comparison as rich tables: per dataset, pairwise, then across datasets."""
    for d in doc["datasets"]:
        table = Table(title=f"{d['dataset_id']}: final {d['score']}")
        for col in ("algorithm", "seeds", "mean ± std", "IQM [95% CI]"):
            table.add_column(col, justify="left" if col == "algorithm" else "right")
        for row in d["rows"]:
            if not row["n_seeds"]:
                table.add_row(row["algo"], "0", "no runs", "")
                continue
            table.add_row(row["algo"], str(row["n_seeds"]), _pm(row["mean"], row["std"], 1),
                          f"{_f(row['iqm'])} [{_f(row['iqm_ci'][0])}, {_f(row['iqm_ci'][1])}]")
        console.print(table)
        if d["pairs"]:
            pairs = Table(title="pairwise")
            for col in ("A vs B", "P(A > B)", "mean(A) - mean(B) [95% CI]"):
                pairs.add_column(col, justify="left" if col == "A vs B" else "right")
            for p in d["pairs"]:
                pairs.add_row(f"{p['a']} vs {p['b']}", _f(p["p_a_beats_b"], 2),
                              f"{_f(p['diff_mean'])} [{_f(p['diff_ci'][0])}, "
                              f"{_f(p['diff_ci'][1])}]")
            console.print(pairs)
        for e in d["excluded"]:
            console.print(f"[yellow]excluded[/] {e['path']}: {e['reason']}", highlight=False)
        if d.get("mixed_protocols"):
            console.print(f"[yellow]mixed protocols[/] (--allow-mixed): {d['mixed_protocols']}",
                          highlight=False)
    for p in doc["overall"]:
        console.print(f"across {p['datasets']} dataset(s): P({p['a']} > {p['b']}) = "
                      f"{p['p_a_beats_b']:.2f}")
    if doc["missing"]:
        console.print(f"[yellow]no runs of {', '.join(doc['missing'])}[/]; pass --run-missing "
                      "with --datasets to train them")


@app.command("qerror")
def qerror_cmd(
    algos: Annotated[list[str] | None, typer.Option(
        "--algos", help="Algorithm(s), repeatable or comma-separated (default: dql, cql, "
        "iql, diql).")] = None,
    seeds: Annotated[str, typer.Option("--seeds", help="Seeds: 0-4, 0,2,5.")] = "0-4",
    dataset: Annotated[str, typer.Option("--dataset", help="A grid-world dataset id.")] = GRID_DATASET,
    runs: Annotated[str, typer.Option("--runs", help=RUNS_HELP + " Missing runs are "
                                      "trained into it; complete ones are reused.")] = DEFAULT_RUNS,
    out: Annotated[str | None, typer.Option("--out", help="Folder for <dataset stem>-qerror.* "
                                            "and the maps (default: <runs>/leaderboard; the "
                                            "committed leaderboards/ only when named).")] = None,
    steps: Annotated[int | None, typer.Option("--steps", help="Updates per run (default: the "
                                              "existing runs', else 5000).")] = None,
    eval_every: Annotated[int | None, typer.Option(
        "--eval-every", help="Evaluate every K updates (default: the existing runs').")] = None,
    eval_episodes: Annotated[int | None, typer.Option(
        "--eval-episodes", help="Greedy episodes per evaluation (default: the existing "
        "runs').")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Agent option key=value (repeatable; applied to the algorithms that "
        "have it).")] = None,
    no_figure: Annotated[bool, typer.Option("--no-figure", help="Skip the heat map.")] = False,
    no_maps: Annotated[bool, typer.Option("--no-maps", help="Skip the coverage and policy "
                                          "maps.")] = False,
    no_train: Annotated[bool, typer.Option("--no-train", help="Score existing complete runs "
                                           "only; a missing run is an error.")] = False,
    allow_mixed: Annotated[bool, typer.Option("--allow-mixed", help=MIXED_HELP)] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the table as JSON.")] = False,
) -> None:
    """Grid world: Q error against exact Q* and Q_bc per algorithm, in- and out-of-dataset
    (the paper's Table 1, beside its own numbers), with coverage and policy maps.

    Runs it lacks are trained into --runs (default runs/) with the
    protocol of the runs already there; a --steps or --eval-every that
    differs from them is refused, not answered with the old runs.

    Example: `offbench qerror --algos dql,cql,iql,diql --seeds 0-4
    --dataset offbench/gridworld/partial-v1` (trains into runs/, tables
    into runs/leaderboard/).
    """
    names = _split(algos) or list(DEFAULT_ALGOS)
    doc = run_qerror(names, parse_seeds(seeds), dataset_id=dataset, runs_dir=runs, out=out,
                     overrides=_overrides(set_, steps, eval_every, eval_episodes),
                     figure=not no_figure, maps=not no_maps, train=not no_train,
                     quiet=json_out, allow_mixed=allow_mixed)
    base = qerror_basename(doc["dataset"]["id"])
    if json_out:
        print_json(doc)
        exit_if_excluded(doc["excluded"], 'in the JSON\'s "excluded"')
        return
    _print_qerror(doc)
    console.print(f"written to {doc['out']}/{base}.md, .csv, .json" + ("" if no_figure else ", .png")
                  + ("" if no_maps else " and the coverage and policy maps"), highlight=False)
    for e in doc["excluded"]:
        console.print(f"[yellow]excluded[/] {e['path']}: {e['reason']}", highlight=False)
    exit_if_excluded(doc["excluded"], f"above and in {doc['out']}/{base}.md")


QERROR_COLUMNS = ("total", "total_in", "total_out", "over", "bc_total", "bc_total_in",
                  "bc_total_out", "bc_over")


def _print_qerror(doc: dict) -> None:
    p, refs = doc["pairs"], doc["references"]
    table = Table(title=f"Q error on {doc['dataset']['id']} ({p['in_dataset']} in-dataset, "
                  f"{p['out_of_dataset']} out-of-dataset pairs; support-optimal return "
                  f"{refs['support_optimal_return']:g}, optimal {refs['optimal_return']:g})")
    table.add_column("algorithm")
    for key in QERROR_COLUMNS:
        table.add_column(key.replace("bc_", "Q_bc ").replace("_", " "), justify="right")
    table.add_column("reach goal", justify="right")
    for row in doc["rows"]:
        table.add_row(row["algo"], *[_pm(row[k]["mean"], row[k]["std"]) for k in QERROR_COLUMNS],
                      f"{row['reaches_goal']}/{len(row['seeds'])}")
    console.print(table)
    console.print("total = sum abs(Q - Q*), over = mean (Q - Q*); Q_bc columns: the same "
                  "against the batch-constrained optimum; in / out = pairs in / not in the "
                  "dataset; mean ± std over seeds", highlight=False)
