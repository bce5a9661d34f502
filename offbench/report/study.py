"""A study on the sweep's machinery: variants x datasets x seeds, resumable, in pieces.

A study is a protocol file's settings (``leaderboards/protocol.toml``: each dataset's
episodes, the grid world's targets) at the study's own budget and cadence, for a list of
*variants*: an algorithm, or an algorithm with options (``diql:alpha=zero``). A variant
with options trains into its own runs folder beside the study's (``<runs>@alpha=zero``,
the sweep's folder for a grid point), so its runs never mix with the plain algorithm's.

Cells run through the sweep driver: complete runs are kept, interrupted ones resume from
their last checkpoint, so rerunning a command continues it. ``--piece i/n`` runs the
i-th of n contiguous slices of the cell list (fixed by the study, not by what is done),
and the dry run prints each piece's estimate from the sweep's own calibration.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from offbench.errors import InvalidInputError
from offbench.report.ladder import Ladder, family_of
from offbench.report.runs_index import scan_runs
from offbench.sweep import driver
from offbench.sweep.cells import Cell
from offbench.sweep.costs import (
    Calibration,
    calibrate,
    calibration_cells,
    recorded_eval_s,
    records_under,
    wall_seconds,
)
from offbench.sweep.local import LocalBackend
from offbench.sweep.protocol import cells_of, load_protocol
from offbench.train.protocol import RunProtocol

PIECE_LIMIT_S = 3600.0  # a piece should finish within an hour on the study's workers
# The budget ladder's (and the sensitivity study's tuning) datasets: each classic-control
# environment, LunarLander and one grid world, at four quality levels, each chosen where
# the 10k leaderboard leaves a question: cartpole/medium-v0 (the Q-learners at -3 while
# CQL and BC reach 43: do they catch up?), cartpole/random-v0 (a full spread, IQL first),
# mountaincar/dqlrnd-v0 (the earlier study's swap: DQL fourth to first at 3x),
# acrobot/expert-v0 (BC and CQL at 100, DIQL at 25), lunarlander/medium-v0 (LunarLander's
# widest spread, DQL at -71) and gridworld/partial-v1 (CQL alone at 98: support coverage).
LADDER_DATASETS = ("offbench/cartpole/medium-v0", "offbench/cartpole/random-v0",
                   "offbench/mountaincar/dqlrnd-v0", "offbench/acrobot/expert-v0",
                   "offbench/lunarlander/medium-v0", "offbench/gridworld/partial-v1")


@dataclasses.dataclass(frozen=True)
class Variant:
    """An algorithm with options over the protocol's (none: the algorithm itself)."""

    algo: str
    options: tuple[tuple[str, str], ...] = ()

    @property
    def grid(self) -> str:
        """Its runs folder's suffix, as a sweep names a grid point's (``alpha=zero``)."""
        return ",".join(f"{k}={v}".replace("/", "_") for k, v in self.options)

    @property
    def label(self) -> str:
        return f"{self.algo}[{self.grid}]" if self.options else self.algo


def parse_variants(text: str) -> list[Variant]:
    """``dql,cql,diql:alpha=zero,diql:alpha=one+alpha_norm=dataset`` -> variants."""
    out = []
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        algo, _, rest = item.partition(":")
        opts = []
        for pair in (p for p in rest.split("+") if p) if rest else ():
            key, eq, value = pair.partition("=")
            if not eq or not key or not value:
                raise InvalidInputError(f"variant {item!r}: write options as key=value "
                                        "joined by +, e.g. diql:alpha=zero+expectile=0.9")
            opts.append((key.strip(), value.strip()))
        out.append(Variant(algo.strip(), tuple(opts)))
    if not out or len({v.label for v in out}) < len(out):
        raise InvalidInputError(f"--algos {text!r}: name each variant once, at least one")
    return out


def parse_piece(text: str | None) -> tuple[int, int] | None:
    """``2/5`` -> (2, 5): the second of five pieces (1-based)."""
    if text is None:
        return None
    i, _, n = text.partition("/")
    if not (i.isdigit() and n.isdigit() and 1 <= int(i) <= int(n)):
        raise InvalidInputError(f"--piece {text!r}: write i/n with 1 <= i <= n, e.g. 1/8")
    return int(i), int(n)


@dataclasses.dataclass(frozen=True)
class Study:
    runs: Path
    variants: tuple[Variant, ...]
    datasets: tuple[str, ...]
    seeds: tuple[int, ...]
    cells: tuple[Cell, ...]  # dataset by dataset, in the variants' order

    def variant_of(self, cell: Cell) -> Variant:
        return next(v for v in self.variants if v.algo == cell.algo and v.grid == cell.grid)


def build_study(protocol: str | Path, runs: str | Path, variants: Sequence[Variant],
                datasets: Sequence[str], seeds: Sequence[int], num_updates: int,
                eval_every: int, cell_seeds: int | None = None) -> Study:
    """The study's cells: the protocol file's settings per dataset, the study's budget and
    cadence over them, each variant's options over those; ``cell_seeds`` seeds stacked
    in a cell (default: all, one model; fewer: shorter cells, more of them)."""
    if cell_seeds is not None and cell_seeds < 1:
        raise InvalidInputError(f"--cell-seeds {cell_seeds}: stack at least one seed a cell")
    proto = load_protocol(protocol, {
        "algos": list(dict.fromkeys(v.algo for v in variants)), "datasets": list(datasets),
        "seeds": list(seeds), "num_updates": num_updates,
        "sets": {"eval_every": eval_every}})
    cells = []
    for did in proto.datasets:
        for v in variants:
            settings = {**proto.settings_for(v.algo, did), **dict(v.options)}
            if any(isinstance(x, list) for x in settings.values()):
                raise InvalidInputError(f"{protocol}: a study needs one point per algorithm; "
                                        f"{v.algo}'s settings have a grid")
            size = cell_seeds or len(proto.seeds)
            cells += [Cell(v.algo, did, tuple(proto.seeds[i:i + size]), settings, v.grid)
                      for i in range(0, len(proto.seeds), size)]
    driver.check_cell_options(cells)  # a bad variant option: one line, before anything
    return Study(Path(runs), tuple(variants), tuple(proto.datasets), tuple(proto.seeds),
                 tuple(cells))


def _bounds(count: int, piece: tuple[int, int]) -> tuple[int, int]:
    i, n = piece
    return round((i - 1) * count / n), round(i * count / n)


def piece_cells(cells: Sequence, piece: tuple[int, int] | None) -> list:
    """The i-th of n contiguous slices, as equal in cells as can be."""
    if piece is None:
        return list(cells)
    lo, hi = _bounds(len(cells), piece)
    return list(cells[lo:hi])


def calibration(cells: Sequence[Cell], slots: int) -> Calibration:
    """The sweep's calibration (short copies of the cells, on ``slots`` local workers)."""
    return calibrate(calibration_cells(list(cells), slots), lambda: LocalBackend(slots))


def recorded_calibration(records: Sequence[dict], algos: Sequence[str]) -> Calibration:
    """Rates from complete runs' records instead of a calibration run (``--rates
    recorded``): the medians of what those runs measured, on the machine and under the
    load they ran at, so a plan made on a busy machine is not a busy machine's plan."""
    per: dict[str, dict[str, list[float]]] = {}
    for r in records:
        try:
            k, n = int(r.get("stacked_seeds") or 1), int(r["num_updates"])
            evals = math.ceil(n / int(r["eval_every"])) * int(r["eval_episodes"])
            mine = per.setdefault(r["algo"], {"update": [], "eval": [], "fixed": []})
            mine["update"].append(float(r["train_time_s"]) / (n * k))
            mine["eval"].append(float(r["eval_time_s"]) / (evals * k))
            mine["fixed"].append(max(0.0, float(r["wall_time_s"]) - float(r["train_time_s"])
                                     - float(r["eval_time_s"])))
        except (KeyError, TypeError, ValueError, ZeroDivisionError):
            continue  # an old or damaged record
    lacking = [a for a in algos if a not in per]
    if lacking:
        raise InvalidInputError(f"no recorded runs of {', '.join(lacking)} to take rates "
                                "from; leave --rates out for a calibration run")
    med = {key: {a: statistics.median(per[a][key]) for a in algos}
           for key in ("update", "eval", "fixed")}
    return Calibration(startup_s=0.0, fixed_s=med["fixed"], update_s=med["update"],
                       eval_s=med["eval"], workers=0, updates=0)


def plan_pieces(study: Study, n: int, slots: int, cal: Calibration,
                recorded: dict[str, float], states: list | None = None
                ) -> list[dict[str, Any]]:
    """Per piece: cells, cells still to train and the estimated wall seconds of those
    (``recorded``: evaluation seconds per dataset, :func:`costs.recorded_eval_s`)."""
    states = states or driver.plan(list(study.cells), study.runs)
    out = []
    for i in range(1, n + 1):
        mine = piece_cells(states, (i, n))
        todo = [s.cell for s in mine if s.status == "queued"]
        out.append({"piece": f"{i}/{n}", "cells": len(mine), "to_run": len(todo),
                    "datasets": sorted({s.cell.dataset for s in mine}),
                    "estimated_wall_s": round(wall_seconds(todo, cal, slots, recorded), 1)})
    return out


def pieces_needed(study: Study, slots: int, cal: Calibration, recorded: dict[str, float],
                  limit_s: float = PIECE_LIMIT_S) -> int:
    """The fewest pieces whose estimates are all under ``limit_s`` (each at least a cell)."""
    states = driver.plan(list(study.cells), study.runs)
    for n in range(1, len(study.cells) + 1):
        pieces = plan_pieces(study, n, slots, cal, recorded, states)
        if all(p["estimated_wall_s"] < limit_s for p in pieces):
            return n
    return len(study.cells)


def run_piece(study: Study, piece: tuple[int, int] | None, workers: int,
              on_change: Callable | None = None) -> dict[str, Any]:
    """Train the piece's cells still to train (complete runs kept, partial ones resumed)."""
    states = driver.plan(piece_cells(study.cells, piece), study.runs)
    return driver.run_plan(states, study.runs, lambda: LocalBackend(workers),
                           on_change=on_change)


def score_at(evals: Sequence[dict], point: int, every: int, rule: str) -> float:
    """A run's normalized score at ``point`` updates: its evaluation there (``point``) or
    the mean of its last three up to there (``last3``, protocol v2's final score)."""
    by_update = {int(e["update"]): e.get("normalized") for e in evals}
    want = [point] if rule == "point" else [point - k * every for k in (2, 1, 0)
                                            if point - k * every > 0]
    values = [by_update.get(u) for u in want]
    if any(v is None for v in values):
        return math.nan
    return float(np.mean(values))


def collect(study: Study, points: Sequence[int], rule: str = "point"
            ) -> tuple[Ladder, list[str]]:
    """The complete datasets' scores (every variant, every seed) and the missing cells."""
    rows: dict[str, dict[str, list]] = {v.label: {} for v in study.variants}
    missing, incomplete, indexes = [], set(), {}
    for cell in study.cells:
        root = cell.root(study.runs)
        if root not in indexes:
            indexes[root] = scan_runs(root) if root.is_dir() else None
        index, every = indexes[root], RunProtocol.from_overrides(cell.settings)[0].eval_every
        runs = [r for r in (index.select(cell.dataset, cell.algo) if index else [])
                if r.seed in cell.seeds]
        mine = [[score_at(r.evals, p, every, rule) for p in points] for r in runs]
        if len(runs) < len(cell.seeds) or np.isnan(np.asarray(mine, dtype=float)).any():
            missing.append(f"{study.variant_of(cell).label} on {cell.dataset} (seeds "
                           f"{','.join(map(str, cell.seeds))})")
            incomplete.add(cell.dataset)
        else:
            rows[study.variant_of(cell).label].setdefault(cell.dataset, []).extend(mine)
    done = [d for d in study.datasets if d not in incomplete]
    scores = {v: {d: np.asarray(per[d], dtype=float) for d in done}
              for v, per in rows.items()}
    return Ladder(tuple(points), scores), missing


def regeneration_cost(protocol: str | Path, cal: Calibration, slots: int,
                      records: Sequence[dict] = ()) -> Callable[[dict[str, int]], float]:
    """The full regeneration's estimated wall seconds for a budget per family: every cell
    of ``protocol`` at its family's budget (a family the study did not measure: the
    largest budget chosen), with as many evaluations per run as the file has now."""
    proto = load_protocol(protocol)
    cells = cells_of(proto)
    recorded = recorded_eval_s([*records_under(proto.runs), *records])

    def cost(budgets: dict[str, int]) -> float:
        out = []
        for c in cells:
            have = RunProtocol.from_overrides(c.settings)[0]
            b = budgets.get(family_of(c.dataset), max(budgets.values()))
            evals = max(1, have.num_updates // have.eval_every)
            out.append(dataclasses.replace(c, settings={
                **c.settings, "num_updates": b, "eval_every": max(1, b // evals)}))
        return wall_seconds(out, cal, slots, recorded)

    return cost


def regeneration_cells(protocol: str | Path) -> list[Cell]:
    return cells_of(load_protocol(protocol))


# ---- the scripts' shared command line (scripts/budget_ladder.py, scripts/sensitivity.py) ----

def add_arguments(parser, runs: str, out: str, steps: int, eval_every: int,
                  datasets: Sequence[str]) -> None:
    """The flags both studies take: where, what, how much, which piece."""
    add = parser.add_argument
    add("--protocol", default="leaderboards/protocol.toml",
        help="the protocol file whose per-dataset settings the study runs under")
    add("--runs", type=Path, default=Path(runs), help="the study's runs folder (scratch)")
    add("--out", type=Path, default=Path(out), help="where the Markdown and JSON tables go")
    add("--datasets", default=",".join(datasets))
    add("--seeds", default="0-2")
    add("--cell-seeds", type=int, default=None,
        help="seeds stacked in one cell (default: all; 1: shorter cells for short pieces)")
    add("--steps", type=int, default=steps, help="updates per run")
    add("--eval-every", type=int, default=eval_every)
    add("--workers", type=int, default=None, help="cells at once (default: the cores)")
    add("--piece", default=None, help="run only piece i of n, e.g. 3/16 (see --dry-run)")
    add("--pieces", type=int, default=None,
        help="--dry-run: plan this many pieces (default: the fewest under an hour each)")
    add("--dry-run", action="store_true", help="print the plan and each piece's estimate")
    add("--report-only", action="store_true", help="train nothing; tables from what is done")
    add("--rates", choices=("calibrate", "recorded"), default="calibrate",
        help="estimate with a calibration run here (the sweep's own estimate), or with the "
        "rates the committed runs recorded (a plan made on a busy machine)")


def rates(cells: Sequence[Cell], slots: int, source: str, records: Sequence[dict] = ()
          ) -> Calibration:
    """The seconds a plan is estimated with: a calibration run of ``cells`` here
    (``calibrate``, the sweep's own estimate) or the ``records``' (``recorded``)."""
    if source == "recorded":
        return recorded_calibration(records, list(dict.fromkeys(c.algo for c in cells)))
    return calibration(cells, slots)


def print_plan(study: Study, n: int | None, slots: int, records: Sequence[dict] = (),
               source: str = "calibrate") -> None:
    """The dry run: the rates, then each piece's cells and estimated wall time."""
    todo = [s.cell for s in driver.plan(list(study.cells), study.runs) if s.status == "queued"]
    if not todo:
        print(f"all {len(study.cells)} cells complete in {study.runs}: nothing to run")
        return
    cal = rates(todo, slots, source, records)
    recorded = recorded_eval_s([*records_under(study.runs), *records])
    n = n or pieces_needed(study, slots, cal, recorded)
    pieces = plan_pieces(study, n, slots, cal, recorded)
    seed_updates = sum(c.num_updates * len(c.seeds) for c in todo)
    per_s = ", ".join(f"{a} {1 / u:,.0f}" for a, u in cal.update_s.items())
    print(f"{len(study.cells)} cells ({len(todo)} to run, {seed_updates:,} seed-updates) in "
          f"{study.runs}; {slots} worker(s); seed-updates/s per worker ({source}): {per_s}")
    for p in pieces:
        print(f"  piece {p['piece']}: {p['cells']} cells, {p['to_run']} to run, "
              f"~{p['estimated_wall_s'] / 60:.0f} min ({', '.join(p['datasets'])})")
    total = sum(p["estimated_wall_s"] for p in pieces)
    longest = max(p["estimated_wall_s"] for p in pieces)
    print(f"total ~{total / 3600:.1f} h in {n} pieces, the longest ~{longest / 60:.0f} min; "
          f"run each with --piece i/{n} (rerunning one continues it)")
    if longest >= PIECE_LIMIT_S and len(study.cells[0].seeds) > 1:
        print(f"a piece takes {PIECE_LIMIT_S / 60:.0f} min or more: --cell-seeds 1 makes "
              "shorter cells (one seed each), so shorter pieces")
