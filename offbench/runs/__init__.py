"""The run folder, owned in one place: its files, when a run is complete, the rules for
reusing, resuming and replacing one, its lock, loading its trained agent, and reading
runs (plain folders or packed archives) for reports.

    files       names (CONFIG, METRICS, EVALS, CHECKPOINT, SUMMARY, TB_DIR), run_path,
                the lock, JSON(L) reading and writing, completeness
    settings    the run protocol's fields as a run records them, and their flags
    checkpoint  the checkpoint format (torch)
    reuse       reuse / resume / overwrite decisions
    group       RunGroup, the writer of a training session's folders; provenance
    agent       load_agent: the one way to rebuild a trained agent
    store       where a run's files are read from: its folder or its dataset's archive
    schema      the strict reader of run files (nothing in them is trusted)

Every other module goes through this package; no run file name is spelled outside it.
Names load on first use, so modules that only need file names or protocol settings
(the CLI's flag checks, ``offbench.train.protocol``) do not import torch.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "files": ("CHECKPOINT", "CONFIG", "EVALS", "LOCK", "METRICS", "RECORD_FILES", "RUN_FILES",
              "SUMMARY",
              "TB_DIR", "History", "RunFiles", "append_jsonl", "damaged", "ensure_writable",
              "has_run_files", "is_complete", "locked", "parse_jsonl", "read_json",
              "read_jsonl", "read_run_files", "run_path", "write_json", "write_run_files"),
    "settings": ("COMPARED", "FLAGS", "MAX_SEEDS", "PROTOCOL_KEYS", "TEXT_FLAGS", "spelled"),
    "checkpoint": ("load_checkpoint", "save_checkpoint"),
    "reuse": ("can_resume", "check_reusable", "check_same_run", "missing_seeds",
              "protocol_difference", "recorded_protocol", "resume_point", "run_difference",
              "standing"),
    "group": ("RunGroup", "git_commit", "provenance", "stop_when_orphaned"),
    "agent": ("load_agent", "run_record"),
    "store": ("ARCHIVE_SUFFIX", "INDEX", "MAX_FILE_BYTES", "Archive", "IndexEntry",
              "Refused", "StoredRun", "archive_members", "archive_paths", "archived_runs",
              "folder_runs", "has_file", "load_archive", "pack_bytes", "parse_archive",
              "read_index", "read_regular", "run_file", "run_json", "stored_runs",
              "write_index"),
    "schema": ("RunFileError", "RunIds", "check_run", "damage", "folder_files",
               "folder_seed"),
}
_MODULE = {name: module for module, names in _WHERE.items() for name in names}

__all__ = sorted(_MODULE)


def __getattr__(name: str):
    if name in _MODULE:
        return getattr(importlib.import_module(f"offbench.runs.{_MODULE[name]}"), name)
    raise AttributeError(f"module 'offbench.runs' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE))
