"""The run group: the folders of seeds trained together, from open to summary.

A :class:`RunGroup` opens them under the resume/overwrite rules (:mod:`offbench.runs.reuse`),
logs, records evaluations, checkpoints and finishes; :func:`provenance` is what a run's
config records.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import os
import platform
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from offbench._version import __version__
from offbench.agents.registry import algo_origin
from offbench.envs.evaluate import env_kwargs_of, eval_seed
from offbench.errors import BadProtocolError, DivergedError, OffbenchError
from offbench.fs import atomic_write, remove_stale_temps
from offbench.runs.checkpoint import load_checkpoint, save_checkpoint
from offbench.runs.files import (
    CHECKPOINT,
    CONFIG,
    EVALS,
    METRICS,
    RUN_FILES,
    SUMMARY,
    TB_DIR,
    History,
    append_jsonl,
    damaged,
    ensure_writable,
    has_run_files,
    is_complete,
    locked,
    read_json,
    read_jsonl,
    write_json,
)
from offbench.runs.machine import machine
from offbench.runs.reuse import check_same_run
from offbench.runs.scores import summary_scores
from offbench.runs.settings import DEFAULTS

# Set in worker processes: a worker whose parent died stops at its next log point.
_PARENT_PID: int | None = None


def stop_when_orphaned(parent: int) -> None:
    """In a worker process: stop at the next log point once ``parent`` has died."""
    global _PARENT_PID
    _PARENT_PID = parent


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


def recorded_protocol_fields(protocol: Any) -> dict[str, Any]:
    """The run protocol as ``config.json`` records it: a setting that is off (v1's
    ``final_eval_episodes = 0``) is left out, so a v1 run's record is what it always was
    and a reader takes a missing one as off (:data:`offbench.runs.settings.DEFAULTS`)."""
    fields = dataclasses.asdict(protocol)
    for key, off in DEFAULTS.items():
        if fields.get(key) == off:
            del fields[key]
    return fields


def _score_text(protocol: Any) -> str:
    text = "final = last evaluation; normalized = 100 (R - ref_min) / (ref_max - ref_min)"
    episodes = getattr(protocol, "final_eval_episodes", 0)
    if episodes:
        text += (f"; final_eval = one evaluation of {episodes} episodes after the last "
                 "update, on starts no curve evaluation used, apart from the curve")
    return text


def provenance(algo: str, agent_cls: type, config: Any, protocol: Any, dataset,
               env_id: str) -> dict[str, Any]:
    """What ``config.json`` records: the agent config and the run protocol, kept apart,
    and the machine it starts on."""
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
            **recorded_protocol_fields(protocol),
            "eval_seed": eval_seed(config.seed),
            "policy": "greedy (agent.act)",
            "vectorization": "first episode of each of eval_episodes seeded sub-envs",
            "stacking": "a seed's numbers do not depend on the seeds stacked with it",
            "score": _score_text(protocol),
        },
        "machine": machine(),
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
        held = has_run_files(run_dir)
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
                         and all(is_complete(d) for d in self.dirs))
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

    def finish(self, dataset, final_evals: list[dict[str, Any]] | None = None
               ) -> list[dict[str, Any]]:
        """Write each seed's ``summary.json`` (last: a run without it is incomplete), with
        its final evaluation apart from the curve when the protocol has one."""
        self._adapters()  # a resumed run with nothing left to train still gets its files
        self._close_loggers()  # complete before the summary says the run is
        out, n, t = [], self.protocol.num_updates, self.times
        ups = n / t["train"] if t["train"] > 0 else None
        finals = final_evals or [None] * len(self.dirs)
        for cfg, run_dir, best, final_eval in zip(self.configs, self.dirs, self.bests, finals,
                                                  strict=True):
            evals = read_jsonl(run_dir / EVALS, strict=True)
            if not evals or best is None:
                raise damaged(run_dir / EVALS, "no evaluation recorded")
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
                **summary_scores(evals), "machine": machine(),
                **({"final_eval": final_eval} if final_eval is not None else {}),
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
            raise damaged(path, "records out of order or duplicated")
        if name == EVALS and (not kept or kept[-1]["update"] != update):
            raise damaged(path, f"no evaluation at the checkpoint's update {update}")
        atomic_write(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in kept))
