"""``offbench ope``: offline policy evaluation of trained runs (see :mod:`offbench.ope`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from offbench.cli import app
from offbench.cli._common import console, print_json
from offbench.data import load_dataset
from offbench.errors import InvalidInputError
from offbench.ope import estimator_names, get_estimator
from offbench.ope.driver import check_runs, find_runs, run_ope
from offbench.ope.fqe import FQEConfig
from offbench.report.folders import claim_folder, committed_root
from offbench.report.offline import ope_folder
from offbench.train import DEFAULT_RUNS, parse_seeds


def _split(values: list[str] | None) -> list[str] | None:
    names = [v.strip() for text in values or [] for v in text.split(",") if v.strip()]
    return names or None


def _out_folder(runs: str, out: str | None, dataset_id: str) -> Path:
    """``--out``, or ``<runs>/ope/<dataset>`` (where ``leaderboard build`` finds it)
    unless that lands in the committed leaderboard."""
    if out is not None:
        return Path(out)
    default = ope_folder(runs, dataset_id)
    if committed_root(default) is not None:
        raise InvalidInputError(f"--out defaults to {default}, inside the committed "
                                "leaderboard: pass --out DIR")
    return default


@app.command("ope")
def ope_cmd(
    dataset: Annotated[str, typer.Option("--dataset", help="The dataset the runs trained on; "
                                         "the estimators read it.")],
    runs: Annotated[str, typer.Option("--runs", help="A runs folder (as `offbench eval` "
                                      "writes it) or one run folder.")] = DEFAULT_RUNS,
    algos: Annotated[list[str] | None, typer.Option(
        "--algos", help="Algorithm(s), repeatable or comma-separated (default: every one "
        "with runs).")] = None,
    seeds: Annotated[str | None, typer.Option("--seeds", help="Seeds: 0-4, 0,2,5 (default: "
                                              "all).")] = None,
    estimators: Annotated[list[str] | None, typer.Option(
        "--estimators", help="Estimators, comma-separated (default: fqe,init_q,td,agree; "
        "Q-based ones are skipped for agents without Q-values unless named).")] = None,
    out: Annotated[str | None, typer.Option("--out", help="Folder for one JSON per run, "
                                            "ope.json and ope.md (default: <runs>/ope/<dataset folder>, where "
                                            "`leaderboard build` reads it).")] = None,
    fqe_updates: Annotated[int, typer.Option("--fqe-updates", help="FQE gradient updates.")
                           ] = FQEConfig().updates,
    fqe_seed: Annotated[int, typer.Option("--fqe-seed", help="FQE's seed.")] = 0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the results as JSON.")] = False,
) -> None:
    """Offline policy evaluation: estimate trained policies' values from the data alone (FQE, the agent's own initial-state Q, TD error, action agreement), with exact errors on grid worlds.

    Reads the complete runs of --dataset that keep a checkpoint, or the
    final weights of a run packed with `leaderboard pack --keep-weights`
    (the committed v1 runs keep neither), writes one JSON per run, ope.json and an ope.md table
    with DOPE metrics (abs error, Spearman's rho, regret@1) when there are
    3 runs or more.

    Example: `offbench ope --runs runs --dataset offbench/gridworld/partial-v1
    --algos dql,iql --seeds 0-2`
    """
    names = _split(estimators)
    try:
        fqe = FQEConfig(updates=fqe_updates, seed=fqe_seed)
    except InvalidInputError as exc:  # its fields are --fqe-<name> here
        raise InvalidInputError(f"--fqe-{exc}") from None
    ests = [get_estimator(n, config=fqe) if n == "fqe" else get_estimator(n)
            for n in names or estimator_names()[:4]]
    data = load_dataset(dataset)
    found = find_runs(Path(runs), data, _split(algos), parse_seeds(seeds) if seeds else None)
    plan = check_runs(found, ests, explicit=names is not None)
    folder = claim_folder(_out_folder(runs, out, data.id))
    doc = run_ope(found, plan, data, folder)
    if json_out:
        print_json(doc)
        return
    console.print((folder / "ope.md").read_text(), highlight=False, markup=False)
    console.print(f"written to {folder}/ope.md, ope.json and one JSON per run", highlight=False)
