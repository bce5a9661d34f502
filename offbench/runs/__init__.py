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
Importing the package imports torch (checkpoints, the agent loader); the CLI's entry
module is the one place that defers it.
"""

from __future__ import annotations

from offbench.runs.agent import has_weights, load_agent, run_record
from offbench.runs.checkpoint import final_weights_bytes, load_checkpoint, save_checkpoint
from offbench.runs.files import (
    CHECKPOINT,
    CONFIG,
    EVALS,
    LOCK,
    METRICS,
    PACKED_FILES,
    RECORD_FILES,
    RUN_FILES,
    SUMMARY,
    TB_DIR,
    WEIGHTS,
    History,
    RunFiles,
    append_jsonl,
    damaged,
    ensure_writable,
    has_run_files,
    is_complete,
    locked,
    parse_jsonl,
    read_json,
    read_jsonl,
    read_run_files,
    run_path,
    write_json,
    write_run_files,
)
from offbench.runs.group import RunGroup, git_commit, provenance, stop_when_orphaned
from offbench.runs.reuse import (
    can_resume,
    check_reusable,
    check_same_run,
    missing_seeds,
    protocol_difference,
    recorded_protocol,
    resume_point,
    run_difference,
    standing,
)
from offbench.runs.schema import RunFileError, RunIds, check_run, damage, folder_files, folder_seed
from offbench.runs.settings import (
    COMPARED,
    MAX_SEEDS,
    PROTOCOL_KEYS,
    SPLIT_DEFAULTS,
    SPLITS,
    spelled,
    with_split_defaults,
)
from offbench.runs.store import (
    ARCHIVE_SUFFIX,
    INDEX,
    MAX_FILE_BYTES,
    Archive,
    IndexEntry,
    Refused,
    StoredRun,
    archive_members,
    archive_paths,
    archived_runs,
    folder_runs,
    has_file,
    load_archive,
    pack_bytes,
    parse_archive,
    read_index,
    read_regular,
    run_file,
    run_json,
    stored_runs,
    write_index,
)

__all__ = [
    "ARCHIVE_SUFFIX",
    "Archive",
    "CHECKPOINT",
    "COMPARED",
    "CONFIG",
    "EVALS",
    "History",
    "INDEX",
    "IndexEntry",
    "LOCK",
    "MAX_FILE_BYTES",
    "MAX_SEEDS",
    "METRICS",
    "PACKED_FILES",
    "PROTOCOL_KEYS",
    "RECORD_FILES",
    "RUN_FILES",
    "Refused",
    "RunFileError",
    "RunFiles",
    "RunGroup",
    "RunIds",
    "SPLITS",
    "SPLIT_DEFAULTS",
    "SUMMARY",
    "StoredRun",
    "TB_DIR",
    "WEIGHTS",
    "append_jsonl",
    "archive_members",
    "archive_paths",
    "archived_runs",
    "can_resume",
    "check_reusable",
    "check_run",
    "check_same_run",
    "damage",
    "damaged",
    "ensure_writable",
    "final_weights_bytes",
    "folder_files",
    "folder_runs",
    "folder_seed",
    "git_commit",
    "has_file",
    "has_run_files",
    "has_weights",
    "is_complete",
    "load_agent",
    "load_archive",
    "load_checkpoint",
    "locked",
    "missing_seeds",
    "pack_bytes",
    "parse_archive",
    "parse_jsonl",
    "protocol_difference",
    "provenance",
    "read_index",
    "read_json",
    "read_jsonl",
    "read_regular",
    "read_run_files",
    "recorded_protocol",
    "resume_point",
    "run_difference",
    "run_file",
    "run_json",
    "run_path",
    "run_record",
    "save_checkpoint",
    "spelled",
    "standing",
    "stop_when_orphaned",
    "stored_runs",
    "with_split_defaults",
    "write_index",
    "write_json",
    "write_run_files",
]
