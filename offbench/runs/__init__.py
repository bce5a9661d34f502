"""The run folder, owned in one place: its files, when a run is complete, the rules for
reusing, resuming and replacing one, its lock, loading its trained agent, and reading
runs (plain folders or packed archives) for reports.

    files       names (CONFIG, METRICS, EVALS, CHECKPOINT, SUMMARY, TB_DIR), run_path,
                the lock, JSON(L) reading and writing, completeness
    settings    the run protocol's fields as a run records them, and their flags
    scores      a run's scores from its evaluations (final, last-3 mean, best, final eval)
    machine     the CPU a run trained on (model, vector extensions)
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

from offbench.runs.agent import load_agent, run_record
from offbench.runs.checkpoint import load_checkpoint, save_checkpoint
from offbench.runs.files import (
    CHECKPOINT,
    CONFIG,
    EVALS,
    LOCK,
    METRICS,
    RECORD_FILES,
    RUN_FILES,
    SUMMARY,
    TB_DIR,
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
from offbench.runs.group import (
    RunGroup,
    git_commit,
    provenance,
    recorded_protocol_fields,
    stop_when_orphaned,
)
from offbench.runs.machine import machine, parse_cpuinfo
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
from offbench.runs.scores import (
    BEST_NOTE,
    LAST_K,
    SCORE_RULES,
    best_of,
    final_eval_record,
    last_mean,
    rule_score,
    summary_scores,
)
from offbench.runs.settings import COMPARED, DEFAULTS, MAX_SEEDS, PROTOCOL_KEYS, spelled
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
    "BEST_NOTE",
    "CHECKPOINT",
    "COMPARED",
    "CONFIG",
    "DEFAULTS",
    "EVALS",
    "History",
    "INDEX",
    "IndexEntry",
    "LAST_K",
    "LOCK",
    "MAX_FILE_BYTES",
    "MAX_SEEDS",
    "METRICS",
    "PROTOCOL_KEYS",
    "RECORD_FILES",
    "RUN_FILES",
    "Refused",
    "RunFileError",
    "RunFiles",
    "RunGroup",
    "RunIds",
    "SCORE_RULES",
    "SUMMARY",
    "StoredRun",
    "TB_DIR",
    "append_jsonl",
    "archive_members",
    "archive_paths",
    "archived_runs",
    "best_of",
    "can_resume",
    "check_reusable",
    "check_run",
    "check_same_run",
    "damage",
    "damaged",
    "ensure_writable",
    "final_eval_record",
    "folder_files",
    "folder_runs",
    "folder_seed",
    "git_commit",
    "has_file",
    "has_run_files",
    "is_complete",
    "last_mean",
    "load_agent",
    "load_archive",
    "load_checkpoint",
    "locked",
    "machine",
    "missing_seeds",
    "pack_bytes",
    "parse_archive",
    "parse_cpuinfo",
    "parse_jsonl",
    "protocol_difference",
    "provenance",
    "read_index",
    "read_json",
    "read_jsonl",
    "read_regular",
    "read_run_files",
    "recorded_protocol",
    "recorded_protocol_fields",
    "resume_point",
    "run_difference",
    "run_file",
    "run_json",
    "run_path",
    "rule_score",
    "run_record",
    "save_checkpoint",
    "spelled",
    "standing",
    "stop_when_orphaned",
    "stored_runs",
    "summary_scores",
    "write_index",
    "write_json",
    "write_run_files",
]
