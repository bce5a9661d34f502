"""``offbench leaderboard pack``: each dataset's run folders into one archive.

A runs folder of a few thousand small files (27 datasets x 5 algorithms x 5 seeds x 4
files) becomes one ``<dataset>.tar.gz`` per dataset plus ``index.json`` (each archive's
sha256, member and run counts); every reader (``leaderboard build``, ``compare``,
``qerror``, the sweep's plan) reads archives as it reads folders (``offbench.runs.store``).

Per dataset: the complete runs' files (config, evals, metrics, summary; an archive keeps
no checkpoint, but with ``--keep-weights`` each run's final networks, ``offbench.runs``'
weights file, for ``offbench ope``) are merged with the runs already in its archive, written to a temp file
and renamed over the archive, read back and compared, recorded in the index, and only
then are those run folders removed. An incomplete run (no summary yet) stays a folder,
for the sweep to finish. Anything pack cannot keep (a symlink, a file an archive has no
place for, a checkpoint without ``--drop-checkpoints``, a run already in the archive)
refuses the whole command before anything is written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import shutil
from pathlib import Path
from typing import Any

from offbench.errors import InvalidInputError
from offbench.fs import atomic_write
from offbench.runs import (
    ARCHIVE_SUFFIX,
    CHECKPOINT,
    INDEX,
    PACKED_FILES,
    SUMMARY,
    WEIGHTS,
    IndexEntry,
    Refused,
    StoredRun,
    archive_members,
    final_weights_bytes,
    folder_runs,
    load_archive,
    locked,
    pack_bytes,
    parse_archive,
    read_index,
    read_regular,
    write_index,
)


@dataclasses.dataclass
class DatasetPack:
    """What one dataset folder becomes: its runs' files, old and new, and what is dropped."""

    folder: str
    new: dict[str, dict[str, bytes]]
    old: dict[str, dict[str, bytes]]
    dropped: list[str]

    @property
    def archive(self) -> str:
        return f"{self.folder}{ARCHIVE_SUFFIX}"


def _refuse(what: str, fix: str) -> InvalidInputError:
    return InvalidInputError(f"cannot pack: {what}; {fix} (nothing was packed)")


def _run_files(run: StoredRun, drop_checkpoints: bool, dropped: list[str],
               keep_weights: bool = False) -> dict[str, bytes]:
    """The files of a complete plain run that an archive keeps; with ``keep_weights``
    its checkpoint becomes its final weights (offbench.runs knows their format)."""
    if run.problem:
        raise _refuse(f"{run.rel}: {run.problem}", "replace it with the run's own files")
    extra = sorted(n for n in os.listdir(run.path) if not n.startswith(".")
                   and n not in PACKED_FILES)  # hidden: the lock and dead writers' temp files
    files = {}
    for name in extra:
        if name == CHECKPOINT and (drop_checkpoints or keep_weights):
            dropped.append(f"{run.rel}/{name}")
            if keep_weights:
                files[WEIGHTS] = final_weights_bytes(run.path / CHECKPOINT)
        else:
            raise _refuse(f"{run.rel} holds {name}, which an archive does not keep",
                          "move it out of the runs folder, or pass --keep-weights to keep "
                          "only the final networks or --drop-checkpoints to delete "
                          "checkpoints (qerror needs them: run it first)"
                          if name == CHECKPOINT else "move it out of the run folder")
    for name in PACKED_FILES:
        try:
            files[name] = read_regular(run.path / name)
        except FileNotFoundError:
            continue
        except (OSError, Refused) as exc:
            raise _refuse(f"{run.rel}/{name}: {exc}", "replace it with the run's own file") from None
    return files


def _complete(run: StoredRun) -> bool:
    """Whether a plain run has its summary (written last); an incomplete one stays a
    folder, checkpoint and all, for the sweep or ``--resume`` to finish."""
    return run.problem is not None or os.path.lexists(run.path / SUMMARY)


def plan_pack(root: Path, drop_checkpoints: bool, keep_weights: bool = False
              ) -> list[DatasetPack]:
    """Every dataset folder with runs, read and checked; refuses before anything is written."""
    _, problem = read_index(root)
    if problem:
        raise _refuse(f"{root / INDEX}: {problem}", f"restore it (`git checkout {root / INDEX}`)")
    by_folder: dict[str, list[StoredRun]] = {}
    for run in folder_runs(root):
        if run.rel.count("/") != 2:
            raise _refuse(f"{run.rel}: {run.problem}", "replace the link with the folder")
        if _complete(run):
            by_folder.setdefault(run.rel.split("/")[0], []).append(run)
    plans = []
    for folder, runs in sorted(by_folder.items()):
        dropped: list[str] = []
        new = {r.rel: _run_files(r, drop_checkpoints, dropped, keep_weights) for r in runs}
        plan = DatasetPack(folder, new, {}, dropped)
        path = root / plan.archive
        if os.path.lexists(path):
            archive = load_archive(path)
            if archive.problem:
                raise _refuse(archive.problem, f"restore it (`git checkout {path}`)")
            plan.old = archive.runs
        both = sorted(set(plan.old) & set(new))
        if both:
            raise _refuse(f"{both[0]} is both in {plan.archive} and a folder",
                          "delete one of them")
        plans.append(plan)
    return plans


def _write(root: Path, plan: DatasetPack, index: dict[str, IndexEntry]) -> dict[str, Any]:
    """Archive, verify, index, then remove the folder (under the run folders' locks)."""
    runs = {**plan.old, **plan.new}
    members = archive_members(runs)
    data = pack_bytes(members)
    path = root / plan.archive
    with locked([root / rel for rel in plan.new]):
        atomic_write(path, data)
        back = read_regular(path, len(data))
        if back != data or archive_members(parse_archive(back, plan.folder)) != members:
            raise InvalidInputError(f"{path} did not read back as written; the run folders "
                                    f"in {root / plan.folder} are kept")
        index[plan.archive] = IndexEntry(hashlib.sha256(data).hexdigest(), len(members),
                                         len(runs))
        write_index(root, index)
        for rel in plan.new:
            shutil.rmtree(root / rel)
    for rel in plan.new:  # the algorithm and dataset folders, once empty
        for folder in (root / rel).parent, (root / rel).parent.parent:
            with contextlib.suppress(OSError):
                folder.rmdir()
    return {"archive": plan.archive, "runs": len(runs), "new_runs": len(plan.new),
            "members": len(members), "bytes": len(data), "sha256": index[plan.archive].sha256,
            "dropped": plan.dropped}


def pack_runs(runs: str | Path, drop_checkpoints: bool = False, keep_weights: bool = False
              ) -> dict[str, Any]:
    """Pack every dataset folder of a runs folder into its archive (see the module doc).
    ``keep_weights``: each checkpoint becomes the run's final weights, which ``offbench
    ope`` and ``load_agent`` read from the archive. Returns each archive written (none
    when there is nothing new: packing is idempotent)."""
    root = Path(runs)
    if not root.is_dir():
        raise InvalidInputError(f"no runs folder at '{root}'; pass --runs DIR")
    plans = plan_pack(root, drop_checkpoints, keep_weights)
    index, _ = read_index(root)
    written = [_write(root, plan, index) for plan in plans]
    archives = [p.name for p in root.iterdir() if p.name.endswith(ARCHIVE_SUFFIX)
                and not p.name.startswith(".")]
    return {"runs": str(root), "index": str(root / INDEX), "written": written,
            "archives": len(archives), "packed_runs": sum(w["new_runs"] for w in written),
            "bytes": sum((root / a).stat().st_size for a in archives)}
