"""A new method beside the committed leaderboard (``offbench submit``), and the guard that
keeps ``offbench sweep`` from training anything else into the committed runs.

A submission trains one method under a protocol file's settings (budget, evaluation
cadence, per-dataset groups, seeds) into the user's own folder::

    <out>/runs/          the new method's runs, and copies of the baselines' run records
                         (config, summary, evaluations) for the datasets submitted
    <out>/leaderboard/   its tables and website: the new row beside the baselines

The protocol file's own runs (``leaderboards/runs``) are only read, through
:func:`scan_runs`, whatever their storage. Each dataset's new runs must have the
baselines' run protocol there (:data:`protocols.KEYS` but the data's checksum, which
the training checks); anything else is refused before a cell runs, in one line. Only an
explicit ``updates`` override (a quick look, or a test) trains another budget, and then
every table says "not like for like". A subset of datasets or seeds is allowed and said
in every table: ``ddqn: 2 of 27 datasets, seeds 0-1``.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from offbench.data import catalog_entries
from offbench.errors import BadProtocolError, InvalidInputError, did_you_mean
from offbench.fs import atomic_write, make_dirs
from offbench.report.folders import MARKER, committed_root
from offbench.report.leaderboard import build_leaderboards
from offbench.report.protocols import describe, protocol_of, who
from offbench.report.runs_index import Run, RunIndex, algo_folder, scan_runs
from offbench.report.site import build_site
from offbench.runs import CONFIG, EVALS, SUMMARY, run_path
from offbench.sweep.cells import Cell, seed_text
from offbench.sweep.protocol import SweepProtocol, cells_of, load_protocol, option_names
from offbench.train.protocol import RunProtocol

DEFAULT_OUT = Path("runs") / "submit"  # + the method's name
RUNS, TABLES = "runs", "leaderboard"
# What must match the baselines (the data's sha256 is the training's own check).
COMPARED = ("num_updates", "eval_every", "eval_episodes", "precision", "split", "split_fraction",
            "split_seed")


@dataclasses.dataclass(frozen=True)
class Submission:
    """One method's planned row: its cells, where they go, and what the tables say."""

    algo: str
    protocol: SweepProtocol  # the protocol file as it is (its runs: the baselines)
    out: Path
    datasets: tuple[str, ...]
    seeds: tuple[int, ...]
    updates: int | None  # an explicit budget override: the board is not like for like
    cells: tuple[Cell, ...]
    baselines: RunIndex = dataclasses.field(repr=False, compare=False)  # read once

    @property
    def runs(self) -> Path:
        return self.out / RUNS

    @property
    def tables(self) -> Path:
        return self.out / TABLES

    @property
    def label(self) -> str:
        """``ddqn: 2 of 27 datasets, seeds 0-1`` (+ why it is not like for like)."""
        total = len(self.protocol.datasets)
        text = (f"{self.algo}: {len(self.datasets)} of {total} datasets, seeds "
                f"{seed_text(self.seeds)}")
        if len(self.datasets) == total and self.seeds == self.protocol.seeds:
            text = f"{self.algo}: all {total} datasets, seeds {seed_text(self.seeds)}"
        if self.updates is not None:
            budgets = sorted({c.num_updates for c in cells_of(self.protocol)})
            text += (f"; not like for like: {self.updates} updates vs the protocol's "
                     f"{'/'.join(map(str, budgets))}")
        return f"{text} (protocol {_shown(self.protocol.path)}, baselines from its runs)"


def _shown(path: Path) -> str:
    """A path as a reader in the checkout would type it (relative when below the cwd)."""
    rel = os.path.relpath(path)
    return path.as_posix() if rel.startswith("..") else Path(rel).as_posix()


def plan_submission(algo: str, protocol: str | Path, out: str | Path | None = None,
                    datasets: list[str] | None = None, seeds: list[int] | None = None,
                    updates: int | None = None, sets: dict[str, Any] | None = None
                    ) -> Submission:
    """Check everything and plan the cells; nothing is trained or written here."""
    base = load_protocol(protocol)
    if algo in base.algos:
        raise InvalidInputError(
            f"{algo} is already on the leaderboard of {base.path} (its algos); submit "
            "a method of your own (a plug-in) with --algo NAME")
    picked = _subset(datasets, base.datasets, "datasets", "--datasets", base.path)
    chosen = _subset(seeds, base.seeds, "seeds", "--seeds", base.path)
    target = Path(out) if out is not None else DEFAULT_OUT / algo_folder(algo)
    root = committed_root(target)
    if root is not None:
        raise InvalidInputError(
            f"--out {target} is inside the committed leaderboard {root} (it holds {MARKER}); "
            f"pass --out DIR outside it (default: {DEFAULT_OUT}/{algo_folder(algo)})")
    forced = {**_own_options(algo, sets or {}), **_budget(updates)}
    mine = dataclasses.replace(base, algos=(algo,), datasets=picked, seeds=chosen,
                               runs=(target / RUNS).absolute(), tables=None,
                               committed=False, forced=forced)
    cells = tuple(cells_of(mine))
    if any(c.grid for c in cells):
        raise InvalidInputError(f"{base.path} sweeps a grid of settings; a submission "
                                "trains one setting per dataset (pass a protocol without a grid)")
    sub = Submission(algo, base, target, picked, chosen, updates, cells, scan_runs(base.runs))
    check_like_baselines(sub, sub.baselines)
    return sub


def _subset(asked: list | None, allowed: tuple, what: str, flag: str, path: Path) -> tuple:
    if not asked:
        return tuple(allowed)
    extra = [x for x in asked if x not in allowed]
    if extra:
        shown = seed_text(allowed) if what == "seeds" else f"`offbench sweep --protocol {path} --dry-run` lists them"
        raise InvalidInputError(
            f"{flag}: {extra[0]} is not among the {what} of {path}, so there is no "
            f"baseline to compare with; choose from its {what} ({shown})")
    return tuple(dict.fromkeys(asked))


def _own_options(algo: str, sets: dict[str, Any]) -> dict[str, Any]:
    """``--set``: the method's own options only; a run-protocol key would break like for
    like (the protocol file fixes those)."""
    fixed = {f.name for f in dataclasses.fields(RunProtocol)}
    known = option_names(algo) - fixed
    for key in sets:
        if key in fixed:
            raise InvalidInputError(
                f"--set {key}: the protocol file fixes {key} for every method, so the row "
                "stays like for like; drop it (--steps N trains a quick look, labelled "
                "not like for like)")
        if key not in known:
            raise InvalidInputError(f"--set {key}: not an option of {algo}."
                                    f"{did_you_mean(key, known) or ' Known: ' + ', '.join(sorted(known))}")
    return dict(sets)


def _budget(updates: int | None) -> dict[str, int]:
    if updates is None:
        return {}
    if isinstance(updates, bool) or updates <= 0:
        raise InvalidInputError(f"--steps must be a positive integer, got {updates}")
    return {"num_updates": updates}


def planned_protocol(cell: Cell) -> dict[str, Any]:
    """The fields of :data:`COMPARED` a cell will train with."""
    proto, _ = RunProtocol.from_overrides(cell.settings)
    return {k: getattr(proto, k) for k in COMPARED}


def differs(cell: Cell, runs: list[Run], skip: tuple[str, ...] = ()) -> str | None:
    """How ``cell`` would differ from ``runs`` (one protocol assumed), or None."""
    planned = planned_protocol(cell)
    for run in runs:
        theirs = protocol_of(run)
        keys = tuple(k for k in COMPARED if k not in skip and str(theirs[k]) != str(planned[k]))
        if keys:
            return (f"{cell.algo} would train with {describe(planned, keys)}, the runs there "
                    f"({who(runs)}) have {describe(theirs, keys)}")
    return None


def check_like_baselines(sub: Submission, index: RunIndex) -> None:
    """Every dataset has baselines, and the new cells train with their protocol (only the
    budget may differ, and only when ``updates`` asks)."""
    skip = ("num_updates",) if sub.updates is not None else ()
    for cell in sub.cells:
        runs = [r for r in index.runs if r.dataset_id == cell.dataset]
        if not runs:
            raise InvalidInputError(
                f"no complete baseline runs on {cell.dataset} in {sub.protocol.runs}; "
                "submit datasets the committed leaderboard has (--datasets)")
        found = differs(cell, runs, skip)
        if found:
            raise BadProtocolError(
                f"submit refuses {cell.dataset}: {found}; the row would not be like for "
                f"like; retrain the baselines under {sub.protocol.path} first (or pass "
                "--steps N for a quick look, labelled not like for like)")


def copy_baselines(sub: Submission, index: RunIndex) -> int:
    """The baselines' run records on the submitted datasets, into ``sub.runs`` (the
    board then reads one folder, and a reader of it sees every row's configs); a copy
    that is already there as it should be is left alone. Returns the runs copied."""
    copied = 0
    for run in index.runs:
        if run.dataset_id not in sub.datasets:
            continue
        folder = run_path(sub.runs, run.dataset_id, run.algo, run.seed)
        records = {CONFIG: run.config, EVALS: run.evals,
                   SUMMARY: run.summary}  # the summary last: complete only then
        for name, record in records.items():
            text = _record_text(name, record)
            path = folder / name
            if not (path.is_file() and path.read_text(encoding="utf-8") == text):
                make_dirs(folder)
                atomic_write(path, text)
                copied += name == SUMMARY
    return copied


def _record_text(name: str, record: Any) -> str:
    """A run file's text as the training writes it (JSON, or JSON lines)."""
    if name.endswith(".jsonl"):
        return "".join(json.dumps(r, sort_keys=True) + "\n" for r in record)
    return json.dumps(record, indent=2, sort_keys=True, default=str) + "\n"


def build_board(sub: Submission) -> dict[str, Any]:
    """The submission's tables and website from ``sub.runs`` (its runs and the copies),
    like for like unless ``updates`` said otherwise (then mixed, and labelled)."""
    built = build_leaderboards(sub.runs, sub.tables, datasets=list(sub.datasets),
                               window=sub.protocol.window, label=sub.label,
                               score=sub.protocol.score,
                               allow_mixed=sub.updates is not None)
    standard = catalog_entries()  # a card is made for a standard dataset only
    site = build_site(sub.runs, sub.tables, window=sub.protocol.window,
                      cards=[d for d in sub.datasets if d in standard])
    return {"out": built["out"], "written": len(built["written"]),
            "excluded": built["excluded"], "site": site["index"], "label": sub.label}


# ---- offbench sweep on the committed protocol: regenerate it, nothing else ------------

def check_committed_sweep(proto: SweepProtocol) -> None:
    """A sweep of the committed protocol (``committed = true``, or runs under a folder
    holding the marker) may regenerate the committed leaderboard, or part of it; a run it
    would train otherwise (another algorithm, seeds, budget or setting) is refused here,
    before any cell, in one line pointing to ``offbench submit``."""
    if not (proto.committed or committed_root(proto.runs)):
        return
    base = load_protocol(proto.path)
    other = [a for a in proto.algos if a not in base.algos]
    seeds = [s for s in proto.seeds if s not in base.seeds]
    theirs = {(c.algo, c.dataset): c.settings for c in cells_of(base)}
    changed = [k for k in proto.forced if k != "log_every"
               and any(c.settings.get(k) != theirs.get((c.algo, c.dataset), {}).get(k)
                       for c in cells_of(proto) if c.algo in base.algos)]
    what = (f"--algos {other[0]}" if other else f"--seeds {seed_text(seeds)}" if seeds
            else _flag(changed[0], proto.forced[changed[0]]) if changed else None)
    if what is None:
        return
    algo = other[0] if other else "NAME"
    raise InvalidInputError(
        f"{proto.path} is the committed protocol: a sweep with {what} would train runs it "
        f"does not define into the committed {proto.runs}; train a new method beside the "
        f"committed baselines in your own folder with `offbench submit --algo {algo}` "
        "(or copy the protocol file, with its own runs =, for a sweep of your own)")


def _flag(key: str, value: Any) -> str:
    return f"--steps {value}" if key == "num_updates" else f"--set {key}={value}"


def check_sweep_like_for_like(proto: SweepProtocol, cells: list[Cell]) -> None:
    """Before any cell: a sweep whose new runs would sit beside complete runs of another
    run protocol (on one dataset) could not build its tables; refused in one line."""
    if not proto.runs.is_dir() or proto.tables is None:
        return
    index = scan_runs(proto.runs)
    for cell in cells:
        runs = [r for r in index.runs if r.dataset_id == cell.dataset
                and not (r.algo == cell.algo and r.seed in cell.seeds)]
        found = None if cell.grid else differs(cell, runs)
        if found:
            raise BadProtocolError(
                f"sweep refuses {cell.dataset} in {proto.runs}: {found}, and one table "
                "cannot mix them; give the protocol file another runs = folder, delete the "
                "older runs, or pass --no-tables")
