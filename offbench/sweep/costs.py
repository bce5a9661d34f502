"""What a plan will cost in wall time, before it starts: a calibration on this machine.

A cell's wall time is a worker's start (once per worker: a fresh process, torch), the
dataset's load, the updates, the evaluations and writing the runs back. The calibration
measures each of them as the sweep will meet them: short copies of the plan's first
cells (``CALIBRATION_UPDATES`` updates, one evaluation with the cells' episodes, the same
seeds stacked), run at once, as many as the workers, through the same backend, so a
loaded machine and workers competing for its cores are in the figures. A cell then costs

    fixed (load, build, write back) + updates x update_s + evaluations x eval_s

and the cells are dealt to the workers in the driver's order (the first free worker
takes the next cell). An evaluation's cost depends on the policy (a good CartPole policy
plays 500 steps, an untrained one 10) and the calibration's one evaluation also pays for
making the environment: where complete runs on a dataset recorded their evaluation time,
theirs is used instead.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import math
import statistics
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from offbench.engine import Backend
from offbench.errors import OffbenchError
from offbench.runs import CONFIG, SUMMARY, stored_runs
from offbench.sweep.cells import Cell, seed_text
from offbench.sweep.driver import CellState, plan, run_plan
from offbench.train.protocol import RunProtocol

CALIBRATION_UPDATES = 200


@dataclasses.dataclass(frozen=True)
class Calibration:
    """Seconds measured on this machine, per algorithm (means over its calibration cells)."""

    startup_s: float  # until the slowest worker was ready
    fixed_s: dict[str, float]  # per cell: load, agent build, write back
    update_s: dict[str, float]  # per model update, per stacked seed
    eval_s: dict[str, float]  # per evaluation episode, per stacked seed
    workers: int
    updates: int


def calibration_cells(cells: list[Cell], slots: int) -> list[Cell]:
    """Short copies of the first cells of each algorithm (up to ``slots`` of them, on
    distinct datasets where the plan has several)."""
    picked: list[Cell] = []
    for algo in dict.fromkeys(c.algo for c in cells):
        mine = [c for c in cells if c.algo == algo]
        seen = list({c.dataset: c for c in reversed(mine)}.values())[::-1]
        picked += (seen + mine)[:max(1, min(slots, len(mine)))]
    out = []
    for cell in picked:
        n = min(CALIBRATION_UPDATES, cell.num_updates)
        settings = {**cell.settings, "num_updates": n, "eval_every": n,
                    "log_every": min(n, int(cell.settings.get("log_every", 100)))}
        out.append(dataclasses.replace(cell, settings=settings))
    return out


def calibrate(cells: list[Cell], make_backend: Callable[[], Backend]) -> Calibration:
    """Run ``cells`` (from :func:`calibration_cells`) in a temp folder; the seconds."""
    with tempfile.TemporaryDirectory(prefix="offbench-calibrate-") as tmp:
        states = plan(cells, tmp)
        result = run_plan(states, tmp, make_backend, retries=0)
        failed = next((c for c in result["cells"] if c["status"] == "failed"), None)
        if failed:
            raise OffbenchError(f"the calibration run of {failed['key']} failed: "
                                f"{failed['error']}")
        rows = [(s.cell, row, _summary(s.cell, tmp)) for s, row in
                zip(states, result["cells"], strict=True)]
    per: dict[str, dict[str, list[float]]] = {}
    for cell, row, summ in rows:
        k, n = len(cell.seeds), cell.num_updates
        episodes = int(cell.settings.get("eval_episodes", 10))
        mine = per.setdefault(cell.algo, {"fixed": [], "update": [], "eval": []})
        mine["fixed"].append(max(0.0, row["seconds"] - summ["train_time_s"]
                                 - summ["eval_time_s"]) + row["write_s"])
        mine["update"].append(summ["train_time_s"] / (n * k))
        mine["eval"].append(summ["eval_time_s"] / (episodes * k))  # one evaluation
    return Calibration(
        startup_s=max(result["worker_startup_s"] or [0.0]),
        fixed_s={a: statistics.fmean(v["fixed"]) for a, v in per.items()},
        update_s={a: statistics.fmean(v["update"]) for a, v in per.items()},
        eval_s={a: statistics.fmean(v["eval"]) for a, v in per.items()},
        workers=len(result["worker_startup_s"]) or 1, updates=CALIBRATION_UPDATES)


def _summary(cell: Cell, runs: str) -> dict[str, Any]:
    return json.loads((cell.path(runs, cell.seeds[0]) / SUMMARY).read_text())


def recorded_eval_s(records: Iterable[dict[str, Any]]) -> dict[str, float]:
    """Per dataset, the median seconds of one evaluation episode per stacked seed that
    complete runs recorded (their policies' episode lengths, not an untrained one's).
    A record: a run's summary with its protocol's eval_every and eval_episodes."""
    found: dict[str, list[float]] = {}
    for r in records:
        try:
            evals = math.ceil(r["num_updates"] / r["eval_every"])
            episodes = evals * r["eval_episodes"] + (r.get("final_eval") or {}).get("episodes", 0)
            found.setdefault(r["dataset_id"], []).append(
                r["eval_time_s"] / (episodes * (r.get("stacked_seeds") or 1)))
        except (KeyError, TypeError, ZeroDivisionError):
            continue  # an old or damaged run: the calibration stands alone there
    return {d: statistics.median(v) for d, v in found.items()}


def records_under(runs: str | Path) -> list[dict[str, Any]]:
    """The complete runs' records (for :func:`recorded_eval_s`) in a runs folder."""
    out = []
    for run in stored_runs(runs):  # plain folders and archives alike
        try:
            summary = json.loads(run.read(SUMMARY) or b"")
            config = json.loads(run.read(CONFIG) or b"").get("config", {})
            out.append({**config, **summary})
        except (ValueError, AttributeError, TypeError):
            continue
    return out


def cell_seconds(cell: Cell, cal: Calibration, recorded: dict[str, float]) -> float:
    """One cell's wall time in a worker, under ``cal``."""
    proto, _ = RunProtocol.from_overrides(cell.settings)
    k = len(cell.seeds)
    per_episode = recorded.get(cell.dataset, cal.eval_s[cell.algo])
    evals = math.ceil(proto.num_updates / proto.eval_every)
    return (cal.fixed_s[cell.algo] + proto.num_updates * k * cal.update_s[cell.algo]
            + (evals * proto.eval_episodes + proto.final_eval_episodes) * k * per_episode)


def wall_seconds(cells: list[Cell], cal: Calibration, slots: int,
                 recorded: dict[str, float] | None = None) -> float:
    """The plan's wall time: the workers' start, then the cells dealt in order to the
    first free worker."""
    if not cells:
        return 0.0
    free = [0.0] * max(1, min(slots, len(cells)))
    for cell in cells:
        heapq.heappush(free, heapq.heappop(free) + cell_seconds(cell, cal, recorded or {}))
    return cal.startup_s + max(free)


def estimate(states: list[CellState], runs: str | Path, slots: int,
             make_backend: Callable[[], Backend],
             records: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The plan a dry run prints: cells, seed-updates and the wall time from a calibration
    (``make_backend``: the workers it runs on); ``records``: complete runs' records
    besides those under ``runs`` (e.g. the baselines a submission is compared with)."""
    todo = [s for s in states if s.status == "queued"]
    cal = calibrate(calibration_cells([s.cell for s in todo], slots), make_backend) \
        if todo else None
    recorded = recorded_eval_s([*records_under(runs), *(records or [])])
    source = (f"calibration run ({CALIBRATION_UPDATES} updates on {cal.workers} worker(s), "
              "with start-up and evaluation)") if cal else ""
    return {
        "cells": [{**s.row(), "seeds_text": seed_text(s.cell.seeds)} for s in states],
        "cells_to_run": len(todo), "cells_complete": len(states) - len(todo),
        "seed_updates": sum(s.seed_updates for s in todo), "workers": slots,
        "rates": {a: {"seed_updates_per_s": round(1.0 / u, 1), "source": source}
                  for a, u in (cal.update_s.items() if cal else [])},
        "calibration": dataclasses.asdict(cal) if cal else None,
        "estimated_wall_s": round(wall_seconds([s.cell for s in todo], cal, slots, recorded),
                                  1) if cal else 0.0,
    }
