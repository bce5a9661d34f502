"""The hyperparameter protocol (issue 29): a 3-point grid per key hyperparameter.

On the budget ladder's six datasets (the tuning datasets: the docs name them, so a reader
can discount them), at the chosen budget, 3 seeds: CQL's alpha, IQL's expectile, DIQL's
expectile and its alpha normalization (batch or dataset: two points, all it has), one
option varied at a time around the defaults. Prints and writes the sensitivity table and
applies the stated rule: per option, the value with the best mean normalized score over
every tuning dataset and seed (a tie keeps the default).

    python scripts/sensitivity.py --steps 30000 --dry-run
    python scripts/sensitivity.py --steps 30000 --piece 1/6     # ... 6/6
    python scripts/sensitivity.py --steps 30000 --report-only
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from offbench.agents import get_algo, make_config
from offbench.errors import OffbenchError
from offbench.report import study
from offbench.report.ladder import sensitivity, sensitivity_markdown
from offbench.report.study import LADDER_DATASETS
from offbench.sweep.costs import records_under
from offbench.sweep.protocol import load_protocol
from offbench.train import parse_seeds
from offbench.train.seeds import available_cores

GRID = ("cql:cql_alpha=0.3|1.0|3.0,iql:expectile=0.5|0.7|0.9,diql:expectile=0.5|0.7|0.9,"
        "diql:alpha_norm=batch|dataset")


def grid_variants(text: str, protocol: str, dataset: str
                  ) -> tuple[list[study.Variant], dict[str, list], dict[tuple[str, str], str]]:
    """``cql:cql_alpha=0.3|1|3,...`` -> the variants to train, per algorithm its (label,
    option, value) points, and each option's default (the protocol file's value, else the
    agent's). A default point is the plain algorithm: trained once, however many of its
    options are varied."""
    items = [x.strip() for x in text.split(",") if x.strip()]
    proto = load_protocol(protocol, {"algos": list(dict.fromkeys(
        x.partition(":")[0] for x in items))})
    variants, grid, defaults = {}, {}, {}
    for item in items:
        algo, _, rest = item.partition(":")
        key, eq, values = rest.partition("=")
        if not eq or not key or not values:
            raise OffbenchError(f"--grid item {item!r}: write algo:option=v1|v2|v3")
        have = proto.settings_for(algo, dataset).get(
            key, getattr(make_config(get_algo(algo), {}), key, None))
        for value in values.split("|"):
            is_default = _equal(value, have)
            v = study.Variant(algo) if is_default else study.Variant(algo, ((key, value),))
            variants[v.label] = v
            grid.setdefault(algo, []).append((v.label, key, value))
            if is_default:
                defaults[(algo, key)] = value
    return list(variants.values()), grid, defaults


def _equal(text: str, value) -> bool:
    try:
        return float(text) == float(value)
    except (TypeError, ValueError):
        return text == str(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    study.add_arguments(parser, "scratch/sensitivity/runs", "studies/sensitivity", 10_000,
                        500, LADDER_DATASETS)
    parser.add_argument("--grid", default=GRID, help="algo:option=v1|v2|v3, comma-separated")
    parser.add_argument("--score", choices=("point", "last3"), default="last3",
                        help="a run's score: its final evaluation, or its last three's mean")
    args = parser.parse_args(argv)
    datasets = args.datasets.split(",")
    variants, grid, defaults = grid_variants(args.grid, args.protocol, datasets[0])
    plan = study.build_study(args.protocol, args.runs, variants, datasets,
                             parse_seeds(args.seeds), args.steps, args.eval_every,
                             args.cell_seeds)
    workers = args.workers or available_cores()
    if args.dry_run:
        study.print_plan(plan, args.pieces, workers, records_under("leaderboards/runs"),
                         args.rates)
        return 0
    if not args.report_only:
        result = study.run_piece(plan, study.parse_piece(args.piece), workers)
        if result["counts"]["failed"]:
            return 1
    ladder, missing = study.collect(plan, [args.steps], args.score)
    if missing and not args.report_only:
        print(f"{len(plan.cells) - len(missing)} of {len(plan.cells)} cells complete")
        return 0
    if not ladder.datasets:
        print("no dataset has every grid point's runs yet", file=sys.stderr)
        return 1
    scores = {v: {d: np.asarray(s)[:, 0] for d, s in per.items()}
              for v, per in ladder.scores.items()}
    table = sensitivity(scores, grid, defaults)
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {"budget": args.steps, "score": args.score, "datasets": ladder.datasets,
           "seeds": list(plan.seeds), "missing": missing, "table": table,
           "command": " ".join(["python scripts/sensitivity.py",
                                *(sys.argv[1:] if argv is None else argv)])}
    (args.out / "sensitivity.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = sensitivity_markdown(table, args.steps, ladder.datasets)
    (args.out / "sensitivity.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except OffbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
