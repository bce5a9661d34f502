"""Run directories: the files a run leaves behind, written so none is ever half-visible.

    <out>/<dataset id, '/' -> '__'>/<algo>/seed<k>/
        config.json     resolved config, algo, dataset id + sha256, versions, protocol
        metrics.jsonl   one line per log interval: {"update": u, <metric>: mean, ...}
        evals.jsonl     one line per evaluation: {"update", "returns", "mean_return", "normalized"}
        checkpoint.pt   agent + optimizer + RNG state at the last evaluation (for --resume)
        summary.json    written last; a run without it is incomplete

The leaderboard builder reads exactly these names.
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

import torch

from offbench.errors import OffbenchError

CONFIG = "config.json"
METRICS = "metrics.jsonl"
EVALS = "evals.jsonl"
CHECKPOINT = "checkpoint.pt"
SUMMARY = "summary.json"


def run_path(out: str | Path, dataset_id: str, algo: str, seed: int) -> Path:
    """Where one seed's run of ``algo`` on ``dataset_id`` lives under ``out``."""
    safe_algo = algo.replace(":", ".").replace("/", "_")
    return Path(out) / dataset_id.replace("/", "__") / safe_algo / f"seed{seed}"


def ensure_writable(out: str | Path) -> Path:
    """Create ``out`` and prove a file can be written there, or fail with one line."""
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise OffbenchError(
            f"cannot write runs to '{out}' ({reason}); pass a writable --out"
        ) from None
    return path


def _atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: Path, obj: Any) -> None:
    """Write JSON to a temp file beside ``path`` and rename it into place."""
    data = (json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n").encode()
    _atomic(path, lambda f: f.write(data))


def read_json(path: Path) -> Any:
    """Parse a JSON file written by :func:`write_json`."""
    return json.loads(path.read_text())


def append_jsonl(path: Path, record: dict[str, Any]) -> None:
    """Append one complete line (a crash can only cut the last line, which readers skip)."""
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Every complete record of a JSONL file (a cut-off last line is ignored)."""
    if not path.exists():
        return []
    records = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


def keep_upto(path: Path, update: int) -> None:
    """Drop records written after ``update`` (work lost after the last checkpoint)."""
    kept = [r for r in read_jsonl(path) if r.get("update", 0) <= update]
    data = "".join(json.dumps(r, sort_keys=True) + "\n" for r in kept).encode()
    _atomic(path, lambda f: f.write(data))


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` to a temp file and rename: a kill never leaves a torn checkpoint."""
    _atomic(path, lambda f: torch.save(state, f))


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint onto the CPU; an unreadable one is a user-facing error."""
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user problem
        raise OffbenchError(
            f"cannot read checkpoint {path} ({type(exc).__name__}); delete the run folder "
            "and start again without --resume"
        ) from None


def git_commit() -> str | None:
    """The commit of the offbench source tree, with ``-dirty`` if it has local changes."""
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        )
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root, capture_output=True, text=True, timeout=5,
        )
        return sha.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None
