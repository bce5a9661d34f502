"""Reads run directories (layout: :mod:`offbench.runs`) and decides which runs count.

A run counts only when it is complete (its summary exists with status "complete"
and at least one evaluation) and was trained on the dataset the catalog (or the local
store) knows under that id, byte for byte (same sha256). Anything else is excluded and
listed with the reason, never averaged in.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offbench.data import catalog_entries, store
from offbench.data.ids import parse_id
from offbench.errors import InvalidInputError, OffbenchError
from offbench.runs import (
    ARCHIVE_SUFFIX,
    RECORD_FILES,
    RunFileError,
    StoredRun,
    best_of,
    check_run,
    folder_seed,
    rule_score,
    run_path,
    stored_runs,
)

# Which evaluation field a score kind reads.
_KEY = {"normalized": "normalized", "return": "mean_return"}
# Folder names come from ``run_path`` alone (the one naming rule), asked with placeholders.
_SOME_ID, _SOME_ALGO = "ns/name-v0", "algo"


def dataset_folder(dataset_id: str) -> str:
    """The folder name ``run_path`` gives a dataset id (also the stem of its tables)."""
    return run_path("", dataset_id, _SOME_ALGO, 0).parts[0]


def algo_folder(algo: str) -> str:
    """The folder name ``run_path`` gives an algorithm (``pkg.mod:Class`` -> ``pkg.mod.Class``)."""
    return run_path("", _SOME_ID, algo, 0).parts[1]


def dataset_id_from_folder(folder: str) -> str:
    """Best guess of the id a dataset folder stands for, only for a run whose own files
    do not say (inverts ``run_path``'s '/' -> '__', exact unless an id holds '__')."""
    sep = dataset_folder(_SOME_ID).removeprefix("ns").removesuffix("name-v0")
    return folder.replace(sep, "/")


@dataclass
class Run:
    """One complete, included seed of one algorithm on one dataset."""

    path: Path
    dataset_id: str
    algo: str
    seed: int
    config: dict[str, Any]
    summary: dict[str, Any]
    evals: list[dict[str, Any]]

    @property
    def dataset_sha256(self) -> str | None:
        return _sha_of(self.config, self.summary)

    @property
    def num_updates(self) -> int:
        return int(self.summary.get("num_updates") or self.evals[-1]["update"])

    @property
    def final_return(self) -> float:
        return float(self.evals[-1]["mean_return"])

    @property
    def final_normalized(self) -> float | None:
        v = self.evals[-1].get("normalized")
        return None if v is None else float(v)

    @property
    def best_normalized(self) -> float | None:
        vals = [e.get("normalized") for e in self.evals]
        return None if any(v is None for v in vals) else float(max(vals))

    @property
    def best_return(self) -> float:
        return float(max(e["mean_return"] for e in self.evals))

    def score(self, kind: str, rule: str = "last") -> float | None:
        """The headline score of ``rule`` ('last', 'last3'), normalized when ``kind`` is
        'normalized': from the evaluations, so runs whose summaries predate a rule are
        scored by it the same way."""
        return rule_score(self.evals, _KEY[kind], rule)

    def best(self, kind: str) -> float | None:
        """The best evaluation (optimistic: :data:`offbench.runs.BEST_NOTE`)."""
        return best_of(self.evals, _KEY[kind])

    @property
    def best_update(self) -> int:
        """The update of the best evaluation (by mean return; the first of a tie)."""
        top = max(e["mean_return"] for e in self.evals)
        return next(e["update"] for e in self.evals if e["mean_return"] == top)

    @property
    def final_eval(self) -> dict[str, Any] | None:
        """The final evaluation apart from the curve; None for a run without one (v1)."""
        return self.summary.get("final_eval") or None

    @property
    def seed_updates_per_s(self) -> float | None:
        """Updates of every seed trained with this one, per second of their process's
        training time (a stack of k seeds makes k seed-updates per model update); None
        where the run does not record how many seeds it was trained with."""
        v = self.summary.get("seed_updates_per_s")
        if v is None and self.summary.get("stacked_seeds") is not None:
            per_model = self.summary.get("updates_per_s")
            v = None if per_model is None else per_model * self.summary["stacked_seeds"]
        return None if v is None or not v > 0 else float(v)

    @property
    def wall_time_s(self) -> float | None:
        v = self.summary.get("wall_time_s")
        return None if v is None else float(v)

    @property
    def protocol(self) -> dict[str, Any]:
        cfg = self.config.get("config") or {}
        proto = dict(self.config.get("protocol") or {})
        for key in ("num_updates", "eval_every", "eval_episodes"):
            proto.setdefault(key, cfg.get(key, self.config.get(key)))
        proto["num_updates"] = self.num_updates
        proto.setdefault("precision", "fp32")  # runs from before bf16 existed
        return proto


@dataclass
class Excluded:
    """A run directory left out of every table, and why."""

    path: str
    dataset_id: str | None
    algo: str | None
    seed: int | None
    reason: str
    # the run says it is complete but a file is damaged (not merely unfinished)
    damaged: bool = field(default=False, compare=False)

    def as_dict(self) -> dict[str, Any]:
        return {"path": self.path, "dataset_id": self.dataset_id, "algo": self.algo,
                "seed": self.seed, "reason": self.reason}


@dataclass
class DatasetInfo:
    """What a leaderboard header says about a dataset: checksum and reference scores."""

    dataset_id: str
    sha256: str | None
    sha_source: str
    env_id: str | None = None
    ref_min_score: float | None = None
    ref_max_score: float | None = None
    ref_min_source: str | None = None
    ref_max_source: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(vars(self))


@dataclass
class RunIndex:
    """Included runs grouped by dataset and algorithm, plus the excluded ones."""

    root: Path
    runs: list[Run]
    excluded: list[Excluded]
    datasets_info: dict[str, DatasetInfo] = field(default_factory=dict)

    def datasets(self) -> list[str]:
        return sorted({r.dataset_id for r in self.runs} | {
            e.dataset_id for e in self.excluded if e.dataset_id})

    def algos(self, dataset_id: str) -> list[str]:
        return sorted({r.algo for r in self.runs if r.dataset_id == dataset_id})

    def select(self, dataset_id: str, algo: str) -> list[Run]:
        return sorted((r for r in self.runs if r.dataset_id == dataset_id and r.algo == algo),
                      key=lambda r: r.seed)

    def excluded_for(self, dataset_id: str) -> list[Excluded]:
        return [e for e in self.excluded if e.dataset_id == dataset_id]

    def relpath(self, path: Path) -> str:
        return Path(path).relative_to(self.root).as_posix()


def _sha_of(config: dict, summary: dict | None) -> str | None:
    ds = config.get("dataset") if isinstance(config.get("dataset"), dict) else {}
    return (ds.get("sha256") or config.get("dataset_sha256")
            or (summary or {}).get("dataset_sha256"))


def _catalog_file_sha(entry: dict) -> str | None:
    files = entry.get("files", {})
    info = files.get("data.h5") or next(iter(files.values()), {})
    return info.get("sha256") if isinstance(info, dict) else None


def lookup_dataset(dataset_id: str) -> DatasetInfo | None:
    """The catalog's (else the local store's) sha256 and reference scores for an id."""
    try:
        entry = catalog_entries().get(dataset_id)
    except (OSError, ValueError, OffbenchError):
        entry = None
    source, fields, sha = None, {}, None
    if entry:
        # the catalog keeps reference scores at the top of an entry and in its metadata
        source, sha = "catalog", _catalog_file_sha(entry)
        fields = {**entry.get("metadata", {}), **entry}
    else:
        try:
            manifest = store.read_manifest(store.dataset_dir(dataset_id))
        except OffbenchError:
            manifest = None
        if manifest:
            source, fields = "installed dataset", manifest.get("metadata", {})
            sha = manifest.get("files", {}).get(store.DATA_FILE, {}).get("sha256")
    if source is None:
        return None
    return DatasetInfo(
        dataset_id, sha, source, env_id=fields.get("env_id"),
        ref_min_score=fields.get("ref_min_score"), ref_max_score=fields.get("ref_max_score"),
        ref_min_source=fields.get("ref_min_source"), ref_max_source=fields.get("ref_max_source"),
    )


def _info_from_runs(dataset_id: str, configs: list[dict], sha: str | None,
                    source: str) -> DatasetInfo:
    ds = next((c["dataset"] for c in configs if isinstance(c.get("dataset"), dict)), {})
    return DatasetInfo(
        dataset_id, sha, source, env_id=ds.get("env_id"),
        ref_min_score=ds.get("ref_min_score"), ref_max_score=ds.get("ref_max_score"),
        ref_min_source=ds.get("ref_min_source"), ref_max_source=ds.get("ref_max_source"),
    )


def _unreadable(stored: StoredRun) -> Excluded:
    """A run (or a whole archive) the file layer refused, named as far as its place says."""
    parts = stored.rel.removesuffix(ARCHIVE_SUFFIX).split("/")
    did, _, _ = _folder_ids((parts[0], "", ""))
    algo = parts[1] if len(parts) > 1 else None
    seed = folder_seed(parts[2]) if len(parts) > 2 else None
    return Excluded(stored.rel, did, algo, seed, str(stored.problem), damaged=True)


def _read_run(stored: StoredRun) -> Run | Excluded:
    """One run (a folder, or an archive's members) as a complete candidate run, or why
    it is left out."""
    if stored.problem:
        return _unreadable(stored)
    files = {name: stored.read(name) for name in RECORD_FILES}
    return run_from_files(stored.path, stored.rel, files)


def run_from_files(d: Path, rel: str, files: dict[str, bytes | None]) -> Run | Excluded:
    """The checked run (:mod:`offbench.runs.schema`) whose files' bytes are ``files``
    (None: missing), found at ``d`` (``rel`` under the runs folder), or why it is left out
    (named by its files' ids where they were readable, else by its folders')."""
    folders = tuple(d.parts[-3:])
    try:
        ids, config, summary, evals = check_run(files, folders)
    except RunFileError as exc:
        did, algo, seed = _folder_ids(folders) if exc.ids is None else (
            exc.ids.dataset_id, exc.ids.algo, exc.ids.seed)
        return Excluded(rel, did, algo, seed, exc.reason, damaged=not exc.incomplete)
    return Run(d, ids.dataset_id, ids.algo, ids.seed, config, summary, evals)


def _folder_ids(folders: tuple[str, ...]) -> tuple[str | None, str, int | None]:
    """What the folder names alone say of a run whose files do not (a folder that is no
    safe dataset id names none, so no table is made for it)."""
    did = dataset_id_from_folder(folders[0])
    try:
        parse_id(did)
    except InvalidInputError:
        did = None
    return did, folders[1], folder_seed(folders[2])


def _reference(did: str, group: list[Run], expected_sha: dict[str, str] | None,
               lookup: bool) -> DatasetInfo:
    """What the runs of ``did`` must have been trained on: given, catalog/store, or majority."""
    configs = [r.config for r in group]
    if expected_sha and did in expected_sha:
        return _info_from_runs(did, configs, expected_sha[did], "given")
    info = lookup_dataset(did) if lookup else None
    if info is not None:
        base = _info_from_runs(did, configs, info.sha256, info.sha_source)
        for key, value in base.as_dict().items():
            if getattr(info, key) is None:
                setattr(info, key, value)
        return info
    shas = Counter(r.dataset_sha256 for r in group)
    top = max(sorted(shas, key=str), key=lambda s: shas[s]) if shas else None
    return _info_from_runs(did, configs, top, "runs (not verified: dataset is neither in the "
                           "catalog nor installed)")


def scan_runs(
    root: str | Path,
    expected_sha: dict[str, str] | None = None,
    lookup: bool = True,
) -> RunIndex:
    """Read every run under ``root``; include the complete ones on the expected dataset.

    ``expected_sha`` maps a dataset id to the sha256 its runs must have been trained on
    (tests pass it; otherwise the catalog, then the installed store is asked, when
    ``lookup``). With no reference at all, runs must agree with the majority of their
    dataset's complete runs, and the header says the checksum is unverified.
    """
    root = Path(root)
    if not root.is_dir():
        raise InvalidInputError(
            f"no runs folder at '{root}'; train some with `offbench eval --out {root}` "
            "or pass --runs DIR"
        )
    index = RunIndex(root=root, runs=[], excluded=[])
    by_dataset: dict[str, list[Run]] = {}
    for stored in stored_runs(root):
        found = _read_run(stored)
        if isinstance(found, Excluded):
            index.excluded.append(found)
        else:
            by_dataset.setdefault(found.dataset_id, []).append(found)
    for did in sorted(set(by_dataset) | {e.dataset_id for e in index.excluded if e.dataset_id}):
        group = by_dataset.get(did, [])
        info = index.datasets_info[did] = _reference(did, group, expected_sha, lookup)
        for run in group:
            if info.sha256 is not None and run.dataset_sha256 != info.sha256:
                index.excluded.append(Excluded(
                    index.relpath(run.path), did, run.algo, run.seed,
                    f"dataset sha256 {str(run.dataset_sha256)[:12]} differs from "
                    f"{info.sha_source} {info.sha256[:12]} (another version of the data)"))
            else:
                index.runs.append(run)
    index.runs.sort(key=lambda r: (r.dataset_id, r.algo, r.seed))
    index.excluded.sort(key=lambda e: e.path)
    return index
