"""The budget ladder (issue 29): where along 100,000 updates the rankings settle.

Trains every variant (an algorithm, or one with options: ``diql:alpha=zero``) on six
representative datasets for 100,000 updates, 3 seeds, evaluating every 5,000, under the
leaderboard protocol's per-dataset settings, then reports at 10k, 30k and 100k: the IQM
per dataset, per quality level and per environment family, the pairs that swap against
100k, Kendall's tau against the 100k ranking, and the budget rule: per family the
smallest budget with tau >= 0.8, under a 12 h cap on the full regeneration of the
leaderboards by the sweep's own estimate (a calibration on this machine).

Resumable and in pieces (complete runs are kept; an interrupted piece resumes):

    python scripts/budget_ladder.py --dry-run            # the plan, minutes per piece
    python scripts/budget_ladder.py --piece 1/16         # ... up to 16/16, any order
    python scripts/budget_ladder.py --report-only        # the tables, into --out

The datasets (``study.LADDER_DATASETS``, where the choice is argued) cover each
classic-control environment, LunarLander and one grid world, at four quality levels.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

from offbench.agents import builtin_names
from offbench.errors import OffbenchError
from offbench.report import study
from offbench.report.ladder import TAU_AGREES, choose_budgets, ladder_markdown, ladder_tables
from offbench.sweep.costs import records_under
from offbench.train import parse_seeds
from offbench.train.seeds import available_cores

# Every built-in algorithm (BCQ too, once it is one) and DIQL's distance ablation.
ALGOS = ",".join([*builtin_names(), "diql:alpha=zero", "diql:alpha=one", "diql:alpha=random"])
REGEN_WORKERS = 2  # the cap is 12 h of 2-core wall time
COMMITTED_RUNS = "leaderboards/runs"  # their evaluation times (and, --rates recorded, rates)


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    study.add_arguments(parser, "scratch/ladder/runs", "studies/ladder", 100_000, 5_000,
                        study.LADDER_DATASETS)
    add = parser.add_argument
    add("--algos", default=ALGOS, help="variants: algo or algo:key=value+key=value")
    add("--points", default="10000,30000,100000", help="the budgets compared (the last: "
        "the reference ranking)")
    add("--score", choices=("point", "last3"), default="point",
        help="a run's score at a budget: its evaluation there, or its last three's mean")
    add("--cap-hours", type=float, default=12.0, help="the regeneration's cost cap")
    add("--no-cost", action="store_true", help="apply the rule without the cost cap (no "
        "calibration run)")
    args = parser.parse_args(argv)
    args.command = " ".join(["python scripts/budget_ladder.py",
                             *(sys.argv[1:] if argv is None else argv)])
    return args


def report(args: argparse.Namespace, plan: study.Study, points: list[int]) -> int:
    ladder, missing = study.collect(plan, points, args.score)
    if missing and not args.report_only:
        print(f"{len(plan.cells) - len(missing)} of {len(plan.cells)} cells complete; the "
              "tables come once all are (or now, with --report-only)")
        return 0
    if not ladder.datasets:
        print("no dataset has every variant's runs yet: nothing to report", file=sys.stderr)
        return 1
    doc = ladder_tables(ladder)
    doc.update(score=args.score, seeds=list(plan.seeds), missing=missing,
               command=args.command)
    family_tau = {f: {p: g["tau"][str(p)] for p in points}
                  for f, g in doc["per_family"].items()}
    if args.no_cost:
        doc["rule"] = choose_budgets(family_tau, lambda b: 0.0, None, TAU_AGREES)
    else:
        cost = regeneration(args)[1]
        doc["rule"] = choose_budgets(family_tau, cost, args.cap_hours * 3600, TAU_AGREES)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ladder.json").write_text(json.dumps(doc, indent=1) + "\n")
    md = ladder_markdown(doc) + (f"\nNot yet complete: {', '.join(missing)}\n" if missing
                                 else "")
    (args.out / "ladder.md").write_text(md)
    print(md)
    return 0


def regeneration(args: argparse.Namespace) -> tuple[int, Callable[[dict[str, int]], float]]:
    """(cells, their estimated wall seconds for a budget per family) of the full
    regeneration of ``--protocol`` on 2 workers, at ``--rates``."""
    cells = study.regeneration_cells(args.protocol)
    cal = study.rates(cells, REGEN_WORKERS, args.rates, records_under(COMMITTED_RUNS))
    return len(cells), study.regeneration_cost(args.protocol, cal, REGEN_WORKERS)


def print_regeneration(args: argparse.Namespace, points: list[int]) -> None:
    """What the rule weighs: the full regeneration at each budget, by the sweep's estimate."""
    n, cost = regeneration(args)
    print(f"full regeneration of {args.protocol} ({n} cells, {REGEN_WORKERS} workers, "
          f"{args.rates} rates; cap {args.cap_hours:g} h), one budget everywhere:")
    for p in points:
        print(f"  at {p:,} updates: ~{cost({'every family': p}) / 3600:.1f} h")


def main(argv: list[str] | None = None) -> int:
    args = arguments(argv)
    points = [int(p) for p in args.points.split(",") if p.strip().isdigit()]
    if len(points) != len(args.points.split(",")) or points != sorted(set(points)) or (
            points[-1] > args.steps or any(p % args.eval_every for p in points)):
        raise OffbenchError(f"--points {args.points}: increasing multiples of --eval-every "
                            f"{args.eval_every}, the last at most --steps {args.steps}")
    plan = study.build_study(args.protocol, args.runs, study.parse_variants(args.algos),
                             args.datasets.split(","), parse_seeds(args.seeds), args.steps,
                             args.eval_every, args.cell_seeds)
    workers = args.workers or available_cores()
    if args.dry_run:
        study.print_plan(plan, args.pieces, workers, records_under(COMMITTED_RUNS), args.rates)
        if not args.no_cost:
            print_regeneration(args, points)
        return 0
    if not args.report_only:
        result = study.run_piece(plan, study.parse_piece(args.piece), workers)
        print(f"trained {result['counts']['done']} cell(s), kept "
              f"{result['counts']['complete']}, failed {result['counts']['failed']}")
        if result["counts"]["failed"]:
            return 1
    return report(args, plan, points)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except OffbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
