"""Run folders: what a run leaves behind, and the run group that writes it.

    <out>/<dataset id, '/' -> '__'>/<algo>/seed<k>/
        config.json     agent config, run protocol, algo, dataset id + sha256, versions
        metrics.jsonl   one line per log interval: {"update": u, <metric>: mean, ...}
        evals.jsonl     one line per evaluation: {"update", "returns", "mean_return", "normalized"}
        checkpoint.pt   agent + optimizer + RNG state at the last evaluation (for --resume)
        summary.json    written last; a run without it is incomplete
        .lock           held while a process writes the folder
        tb/             with --logger tensorboard: one TensorBoard event file (a copy of
                        the JSONL; see offbench.train.loggers)

The leaderboard builder reads exactly these names. A :class:`RunGroup` owns the folders
of the seeds trained together: it opens them under the resume/overwrite rules, logs,
records evaluations, checkpoints and finishes. The checkpoint format lives here only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import math
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from filelock import FileLock, Timeout

from offbench.errors import (
    BadProtocolError,
    BusyError,
    DamagedDataError,
    DivergedError,
    InvalidInputError,
    OffbenchError,
)
from offbench.fs import atomic_write, make_dirs, remove_stale_temps
from offbench.train.loggers import TB_DIR, History
from offbench.train.protocol import spelled

CONFIG = "config.json"
METRICS = "metrics.jsonl"
EVALS = "evals.jsonl"
CHECKPOINT = "checkpoint.pt"
SUMMARY = "summary.json"
LOCK = ".lock"
RUN_FILES = (CONFIG, METRICS, EVALS, CHECKPOINT, SUMMARY)
_PROTOCOL_KEYS = ("num_updates", "eval_every", "eval_episodes", "log_every", "precision")

# Set in worker processes: a worker whose parent died stops at its next log point.
_PARENT_PID: int | None = None


def run_path(out: str | Path, dataset_id: str, algo: str, seed: int) -> Path:
    """Where one seed's run of ``algo`` on ``dataset_id`` lives under ``out``."""
    safe_algo = algo.replace(":", ".").replace("/", "_")
    return Path(out) / dataset_id.replace("/", "__") / safe_algo / f"seed{seed}"


def ensure_writable(out: str | Path) -> Path:
    """Create ``out`` and prove a file can be written there, or fail with one line."""
    path = Path(out)
    try:
        make_dirs(path)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InvalidInputError(
            f"cannot write runs to '{out}' ({reason}); pass a writable --out"
        ) from None
    return path


def write_json(path: Path, obj: Any) -> None:
    atomic_write(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def read_json(path: Path) -> Any:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise _damaged(path, f"unreadable JSON ({type(exc).__name__})") from None


def append_jsonl(path: Path, record: dict[str, Any]) -> None:
    """Append one complete line (a crash can only cut the last line, which readers skip)."""
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")


def read_jsonl(path: Path, strict: bool = False) -> list[dict[str, Any]]:
    """Every complete record of a JSONL file; a cut-off last line (no newline) is ignored.

    ``strict``: a complete line that is not a record with an integer ``update`` is damage.
    """
    if not path.exists():
        return []
    return parse_jsonl(path.read_bytes(), strict, path)


def parse_jsonl(data: bytes | None, strict: bool = False, path: Path | None = None
                ) -> list[dict[str, Any]]:
    """:func:`read_jsonl` of a file's bytes (None: no file, no records); ``path`` names
    the file in a ``strict`` error."""
    records: list[dict[str, Any]] = []
    if data is None:
        return records
    lines = data.decode("utf-8", errors="replace").split("\n")
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if isinstance(record, dict) and type(record.get("update")) is int:
            records.append(record)
        elif strict and i < len(lines) - 1:
            raise _damaged(path, f"line {i + 1} is not a run record")
    return records


def _damaged(path: Path, what: str) -> DamagedDataError:
    return DamagedDataError(
        f"{path} is damaged ({what}); pass --overwrite to start the run again, or delete "
        f"{Path(path).parent}"
    )


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` through the atomic writer: a kill never leaves a torn checkpoint.

    Serialized in memory first: torch's writer turns a full disk into a RuntimeError
    ("unexpected pos"), while the plain write gives the OSError (ENOSPC) it is."""
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write(path, buf.getvalue())


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read and check a checkpoint onto the CPU; weights only, so it cannot run code."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user problem
        raise _damaged(path, f"cannot be read as a weights-only checkpoint: "
                                 f"{type(exc).__name__}") from None
    kinds = {"algo": str, "config": dict, "agent": dict, "generator": torch.Tensor,
             "torch_rng": torch.Tensor, "train_time_s": (int, float),
             "eval_time_s": (int, float)}
    bad = [k for k, t in kinds.items() if not isinstance(ckpt.get(k) if isinstance(ckpt, dict)
                                                          else None, t)]
    if not isinstance(ckpt, dict) or type(ckpt.get("update")) is not int or ckpt["update"] < 0:
        bad.insert(0, "update")
    if bad:
        raise _damaged(path, f"missing or wrong '{bad[0]}'")
    return ckpt


@functools.lru_cache(maxsize=1)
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


@contextlib.contextmanager
def locked(run_dirs: list[Path]) -> Iterator[None]:
    """Hold every run folder's lock, or fail at once with :class:`BusyError`."""
    with contextlib.ExitStack() as stack:
        for run_dir in run_dirs:
            ensure_writable(run_dir)
            lock = FileLock(str(Path(run_dir) / LOCK), timeout=0)
            try:
                stack.enter_context(lock)
            except Timeout:
                raise BusyError(
                    f"{run_dir} is being written by another offbench process; wait for it "
                    "to finish or pass another --out"
                ) from None
        yield


def resume_point(run_dir: Path) -> tuple[int, bool] | None:
    """(checkpointed update, complete) of a run folder, or None when it has no checkpoint."""
    if not (run_dir / CHECKPOINT).exists():
        return None
    return load_checkpoint(run_dir / CHECKPOINT)["update"], (run_dir / SUMMARY).exists()


def standing(algo: str, config: Any, protocol: Any, dataset, run_dir: Path
             ) -> tuple[str, int]:
    """Where a folder stands for a plain ``offbench eval`` (no --resume, no --overwrite):
    ("empty", 0), ("complete", n) for a finished run of the same run, else refused
    with the flag that continues or replaces it. Reads only."""
    if not any((run_dir / name).exists() for name in RUN_FILES):
        return "empty", 0
    update = None
    if (run_dir / CHECKPOINT).exists():
        ckpt = load_checkpoint(run_dir / CHECKPOINT)
        update = ckpt["update"]
        differ = run_difference(run_dir, algo, config, protocol, dataset, ckpt)
        if differ:
            raise OffbenchError(
                f"{run_dir} already holds a run with other options ({_told(*differ)}); pass "
                "--overwrite to replace it, or another --out")
        if update == protocol.num_updates and (run_dir / SUMMARY).exists():
            return "complete", update
    at = f"checkpoint at update {update}" if update is not None else "no checkpoint yet"
    raise OffbenchError(
        f"{run_dir} holds an unfinished run ({at}); pass --resume to continue it, "
        "--overwrite to start it again, or another --out")


def run_difference(run_dir: Path, algo: str, config: Any, protocol: Any, dataset,
                   ckpt: dict[str, Any] | None = None) -> tuple[str, Any, Any] | None:
    """The first field in which a run folder holds another run than the one asked for:
    (field, the run's value, the value asked for), or None when it is the same run.

    Compared, in this order: the algorithm, the dataset id, the dataset's sha256 (the
    file installed now against the one the run trained on), the run protocol (all but
    num_updates, which a resume may extend) and the agent config, as ``config.json``
    records them and then, given ``ckpt``, as the checkpoint does. A ``config.json`` that
    is missing, unreadable or of the wrong shape is damage (raised), never trained past.
    The one comparison behind ``--resume``, a plain rerun's standing and the sweep's
    resumed cells (its workers resume through ``run_seeds``).
    """
    asked = _identity(algo, dataclasses.asdict(config), dataclasses.asdict(protocol),
                      {"id": dataset.id, "sha256": dataset.sha256})
    records = [_identity(*_recorded(run_dir / CONFIG))]
    if ckpt is not None:
        records.append(_identity(ckpt["algo"], ckpt["config"], ckpt.get("protocol") or {}))
    for record in records:
        for name, have in record.items():
            if name in asked and have != asked[name]:
                return name, have, asked[name]
    return None


def check_same_run(run_dir: Path, algo: str, config: Any, protocol: Any, dataset,
                   ckpt: dict[str, Any] | None = None) -> None:
    """Refuse to resume a folder holding another run (:func:`run_difference`), in one line
    naming the field, both values and the fix."""
    differ = run_difference(run_dir, algo, config, protocol, dataset, ckpt)
    if differ is None:
        return
    name, have = differ[:2]
    if name == "dataset sha256":
        fix = "reinstall the data it trained on"
    elif name in ("algo", "dataset"):
        fix = f"resume with --{name} {have}"
    else:
        fix = f"resume with {spelled(name, have)}"
    raise BadProtocolError(
        f"cannot resume {run_dir}: {_told(*differ)}; {fix}, or start a new run with another "
        "--out (or --overwrite to replace this one)")


def _told(name: str, have: Any, want: Any) -> str:
    if name == "dataset sha256":  # 16 hex digits tell two files apart; 64 fill the line
        have, want = (v[:16] if isinstance(v, str) else v for v in (have, want))
        return (f"the run's dataset has sha256 {have}..., the dataset installed under "
                f"that id now {want}...")
    return f"the run's {name} is {have!r}, this command asks for {want!r}"


def _identity(algo: Any, config: dict, protocol: dict, dataset: dict | None = None
              ) -> dict[str, Any]:
    """What makes two runs the same run, flat and as JSON types (config.json holds lists
    where the config holds tuples), in the order a difference is named."""
    out = {"algo": algo}
    if dataset is not None:
        out.update({"dataset": dataset["id"], "dataset sha256": dataset["sha256"]})
    out.update({k: v for k, v in protocol.items() if k in _PROTOCOL_KEYS and k != "num_updates"})
    out.update({k: v for k, v in sorted(config.items()) if k not in _PROTOCOL_KEYS})
    return json.loads(json.dumps(out, default=str))


def _recorded(path: Path) -> tuple[Any, dict, dict, dict]:
    """(algo, config, protocol, dataset) of a run's ``config.json``, or the damage named."""
    if not path.is_file():
        raise _damaged(path, "missing")
    record = read_json(path)
    kinds = {"algo": str, "config": dict, "protocol": dict, "dataset": dict}
    bad = [k for k, t in kinds.items()
           if not isinstance(record.get(k) if isinstance(record, dict) else None, t)]
    if not bad:
        dataset = record["dataset"]
        bad = [f"dataset.{k}" for k, t in (("id", str), ("sha256", str | None))
               if k not in dataset or not isinstance(dataset[k], t)]
    if bad:
        raise _damaged(path, f"missing or wrong '{bad[0]}'")
    return record["algo"], record["config"], record["protocol"], record["dataset"]


def provenance(algo: str, agent_cls: type, config: Any, protocol: Any, dataset,
               env_id: str) -> dict[str, Any]:
    """What ``config.json`` records: the agent config and the run protocol, kept apart."""
    import platform

    import gymnasium as gym

    from offbench._version import __version__
    from offbench.agents.registry import algo_origin
    from offbench.envs.evaluate import env_kwargs_of, eval_seed

    return {
        "algo": algo,
        "algo_class": f"{agent_cls.__module__}:{agent_cls.__qualname__}",
        "algo_origin": algo_origin(agent_cls),
        "config": dataclasses.asdict(config),
        "dataset": {
            "id": dataset.id, "sha256": dataset.sha256, "env_id": env_id,
            "env_kwargs": env_kwargs_of(dataset), "ref_min_score": dataset.ref_min_score,
            "ref_max_score": dataset.ref_max_score, "transitions": len(dataset),
            "episodes": dataset.num_episodes,
        },
        "protocol": {
            **dataclasses.asdict(protocol),
            "eval_seed": eval_seed(config.seed),
            "policy": "greedy (agent.act)",
            "vectorization": "first episode of each of eval_episodes seeded sub-envs",
            "stacking": "a seed's numbers do not depend on the seeds stacked with it",
            "score": "final = last evaluation; "
                     "normalized = 100 (R - ref_min) / (ref_max - ref_min)",
        },
        "offbench_version": __version__,
        "git_commit": git_commit(),
        "versions": {"python": platform.python_version(), "torch": torch.__version__,
                     "gymnasium": gym.__version__, "numpy": np.__version__},
    }


class RunGroup:
    """The run folders of seeds trained together, from open to summary.

    Use as a context manager: entering locks the folders (unless the caller holds the
    locks), removes dead writers' temp files and applies the resume/overwrite rules.
    Then ``resumed`` / ``complete`` say where the group stands.
    """

    def __init__(self, algo: str, configs: list[Any], run_dirs: list[str | Path], protocol,
                 dataset, *, resume: bool = False, overwrite: bool = False, lock: bool = True,
                 continuing: bool = False, loggers: tuple[type, ...] = ()) -> None:
        self.algo, self.configs, self.protocol = algo, configs, protocol
        self.dataset = dataset  # a resumed run must have trained on this very file
        # Logger classes besides the JSONL (offbench.train.loggers); opened at the first
        # record, so they see the folders after the resume/overwrite rules.
        self.loggers = loggers
        self._open: list[list[Any]] | None = None
        # continuing: the checkpoint ends another process's piece of this same session.
        self.continuing = continuing
        self.resumed_from: int | None = None
        self._session = (time.perf_counter(), 0.0)  # (this piece's start, earlier pieces' s)
        self.dirs = [Path(d) for d in run_dirs]
        self.resume, self.overwrite, self.lock = resume, overwrite, lock
        self.ckpts: list[dict[str, Any]] | None = None
        self.start, self.complete = 0, False
        self.times = {"train": 0.0, "eval": 0.0, "pretrain": 0.0}
        self.bests: list[dict[str, Any] | None] = [None] * len(configs)
        self._exit = contextlib.ExitStack()

    def __enter__(self) -> RunGroup:
        if self.lock:
            self._exit.enter_context(locked(self.dirs))
        try:
            for run_dir in self.dirs:
                ensure_writable(run_dir)
                remove_stale_temps(run_dir)
                self._check_free(run_dir)
            if self.resume and any((d / CHECKPOINT).exists() for d in self.dirs):
                self._load()
        except BaseException:
            self._exit.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        try:
            self._close_loggers()
        finally:
            self._exit.close()

    def _adapters(self) -> list[list[Any]]:
        """Each seed's open loggers, opened on first use with what its JSONL holds (before
        the record at hand is appended)."""
        if not self.loggers:
            return [[] for _ in self.dirs]
        if self._open is None:
            self._open = []
            for run_dir in self.dirs:
                history = History(read_jsonl(run_dir / METRICS), read_jsonl(run_dir / EVALS))
                prov = read_json(run_dir / CONFIG) if (run_dir / CONFIG).exists() else {}
                opened = []
                for cls in self.loggers:
                    logger = cls()
                    logger.open(run_dir, prov, history)
                    opened.append(logger)
                self._open.append(opened)
        return self._open

    def _close_loggers(self) -> None:
        for logger in [x for seed in self._open or [] for x in seed]:
            logger.close()
        self._open = None

    @property
    def resumed(self) -> bool:
        return self.ckpts is not None

    def _check_free(self, run_dir: Path) -> None:
        held = any((run_dir / name).exists() for name in RUN_FILES)
        if held and not (self.resume or self.overwrite):
            raise OffbenchError(
                f"{run_dir} already holds a run; pass --resume to continue it, --overwrite to "
                "replace it, or another --out"
            )
        if self.overwrite and not self.resume:
            for name in RUN_FILES:
                (run_dir / name).unlink(missing_ok=True)

    def _load(self) -> None:
        paths = [d / CHECKPOINT for d in self.dirs]
        missing = [p for p in paths if not p.exists()]
        ckpts = [load_checkpoint(p) for p in paths if p.exists()]
        if missing or len({c["update"] for c in ckpts}) > 1:
            raise BadProtocolError(
                f"the runs in {self.dirs[0].parent} stand at different checkpoints; resume "
                "them through `offbench eval --resume`, which groups them by checkpoint")
        for ckpt, cfg, run_dir in zip(ckpts, self.configs, self.dirs, strict=True):
            check_same_run(run_dir, self.algo, cfg, self.protocol, self.dataset, ckpt)
        update = ckpts[0]["update"]
        if update > self.protocol.num_updates:
            raise BadProtocolError(
                f"{self.dirs[0]} is already at update {update}, beyond --steps "
                f"{self.protocol.num_updates}; resume with --steps {update} or more")
        self.complete = (update == self.protocol.num_updates
                         and all((d / SUMMARY).exists() for d in self.dirs))
        if self.complete:
            return
        for run_dir in self.dirs:
            _keep_upto(run_dir, update)
            (run_dir / SUMMARY).unlink(missing_ok=True)
        self.ckpts, self.start = ckpts, update
        first = ckpts[0]
        self.times = {"train": float(first["train_time_s"]), "eval": float(first["eval_time_s"]),
                      "pretrain": float(first.get("pretrain_time_s", 0.0))}
        self.bests = [c.get("best") for c in ckpts]
        self.resumed_from = update or None
        if self.continuing:
            self.resumed_from = first.get("resumed_from")
            self._session = (self._session[0], float(first.get("session_s", 0.0)))

    def begin(self, provenances: list[dict[str, Any]]) -> None:
        """A fresh start: clear the folders and write each seed's ``config.json``."""
        for run_dir, prov in zip(self.dirs, provenances, strict=True):
            for name in RUN_FILES:
                (run_dir / name).unlink(missing_ok=True)
            # A replaced run's event files would show its curves beside the new run's.
            shutil.rmtree(run_dir / TB_DIR, ignore_errors=True)
            write_json(run_dir / CONFIG, prov)

    def log(self, update: int, records: list[dict[str, float]], phase: str | None = None
            ) -> None:
        """Append each seed's metrics; a non-finite one means the run diverged."""
        if _PARENT_PID is not None and os.getppid() != _PARENT_PID:
            os._exit(1)  # orphaned worker: the files are consistent at a log point
        adapters = self._adapters()
        for i, (record, run_dir) in enumerate(zip(records, self.dirs, strict=True)):
            bad = [k for k, v in record.items() if not math.isfinite(v)]
            if bad:
                raise DivergedError(
                    f"{self.algo} diverged at update {update} ({bad[0]} is not finite); try "
                    "a smaller --set lr=... or --set huber=true")
            extra = {"phase": phase} if phase else {}
            line = {"update": update, **extra, **record}
            append_jsonl(run_dir / METRICS, line)
            for logger in adapters[i]:
                logger.write_metrics(update, line)

    def record_eval(self, update: int, returns: list[list[float]], normalize) -> list[float]:
        """Append each seed's evaluation and keep its best; returns the mean returns."""
        means, adapters = [], self._adapters()
        for k, (rets, run_dir) in enumerate(zip(returns, self.dirs, strict=True)):
            mean = float(np.mean(rets))  # numpy's pairwise sum, as the runs always used
            norm = normalize(mean)
            norm = None if norm is None else float(norm)
            line = {"update": update, "returns": rets, "mean_return": mean,
                    "normalized": norm}
            append_jsonl(run_dir / EVALS, line)
            for logger in adapters[k]:
                logger.write_eval(update, line)
            if self.bests[k] is None or mean > self.bests[k]["mean_return"]:
                self.bests[k] = {"update": update, "mean_return": mean, "normalized": norm}
            means.append(mean)
        return means

    def checkpoint(self, update: int, states: list[dict[str, Any]],
                   generators: list[torch.Generator]) -> None:
        """Make the logs durable, then write each seed's checkpoint (each one atomic)."""
        for run_dir in self.dirs:
            for name in (METRICS, EVALS):
                with open(run_dir / name, "rb+") as f:
                    os.fsync(f.fileno())
        for k, (cfg, run_dir) in enumerate(zip(self.configs, self.dirs, strict=True)):
            save_checkpoint(run_dir / CHECKPOINT, {
                "algo": self.algo, "config": dataclasses.asdict(cfg),
                "protocol": dataclasses.asdict(self.protocol), "update": update,
                "agent": states[k], "generator": generators[k].get_state(),
                "torch_rng": torch.get_rng_state(), "train_time_s": self.times["train"],
                "eval_time_s": self.times["eval"], "pretrain_time_s": self.times["pretrain"],
                "best": self.bests[k], "stack_size": len(self.configs),
                "resumed_from": self.resumed_from, "session_s": self.session_s(),
            })

    def session_s(self) -> float:
        """Wall time of this `offbench eval` session so far, over every piece of it."""
        started, before = self._session
        return before + time.perf_counter() - started

    def restore(self, generators: list[torch.Generator]) -> list[dict[str, Any]]:
        """Set the RNGs from the checkpoints; returns each seed's agent state."""
        for g, ckpt in zip(generators, self.ckpts, strict=True):
            g.set_state(ckpt["generator"])
        torch.set_rng_state(self.ckpts[0]["torch_rng"])
        return [c["agent"] for c in self.ckpts]

    def summaries(self) -> list[dict[str, Any]]:
        return [read_json(d / SUMMARY) for d in self.dirs]

    def finish(self, dataset) -> list[dict[str, Any]]:
        """Write each seed's ``summary.json`` (last: a run without it is incomplete)."""
        self._adapters()  # a resumed run with nothing left to train still gets its files
        self._close_loggers()  # complete before the summary says the run is
        out, n, t = [], self.protocol.num_updates, self.times
        ups = n / t["train"] if t["train"] > 0 else None
        for cfg, run_dir, best in zip(self.configs, self.dirs, self.bests, strict=True):
            evals = read_jsonl(run_dir / EVALS, strict=True)
            if not evals or best is None:
                raise _damaged(run_dir / EVALS, "no evaluation recorded")
            final = evals[-1]
            summary = {
                "status": "complete", "algo": self.algo, "dataset_id": dataset.id,
                "dataset_sha256": dataset.sha256, "seed": cfg.seed, "num_updates": n,
                "final_update": final["update"], "final_return": final["mean_return"],
                "final_normalized": final["normalized"], "best_return": best["mean_return"],
                "best_normalized": best["normalized"], "best_update": best["update"],
                "score_note": None if final["normalized"] is not None
                else "no reference scores: raw returns",
                "updates_per_s": ups, "stacked_seeds": len(self.configs),
                "seed_updates_per_s": None if ups is None else ups * len(self.configs),
                "train_time_s": t["train"], "eval_time_s": t["eval"],
                "pretrain_time_s": t["pretrain"], "wall_time_s": sum(t.values()),
                "session_wall_time_s": self.session_s(), "resumed_from": self.resumed_from,
            }
            write_json(run_dir / SUMMARY, summary)
            out.append(summary)
        return out


def _keep_upto(run_dir: Path, update: int) -> None:
    """Drop records written after the checkpoint; the logs must agree with it."""
    for name in (METRICS, EVALS):
        path = run_dir / name
        records = read_jsonl(path, strict=True)
        kept = [r for r in records if r["update"] <= update]
        steps = [r["update"] for r in kept if r.get("phase") is None]
        if any(b <= a for a, b in zip(steps, steps[1:], strict=False)):
            raise _damaged(path, "records out of order or duplicated")
        if name == EVALS and (not kept or kept[-1]["update"] != update):
            raise _damaged(path, f"no evaluation at the checkpoint's update {update}")
        atomic_write(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in kept))
