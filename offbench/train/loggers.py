"""Loggers: where a run's records go besides its JSONL files, behind one small interface.

The run's metrics and evaluations JSONL files are always written (logger ``jsonl``) and stay the
source of truth: the leaderboard, resume and every reader use them. Other loggers get a
copy of each record as it is written, one logger object per run folder:

    logger = MyLogger()                      # no arguments, cheap: it is also built once
                                             # up front, so a missing package fails there
    logger.open(run_dir, provenance, history)
    logger.write_metrics(update, record)     # record: the exact metrics line
    logger.write_eval(update, record)        # record: the exact evaluation line
    logger.close()

``history`` holds the records already in the run's JSONL when the logger opens (none on a
fresh run; those up to the checkpoint on a resume, or where the previous worker cut the
seed). Records a crashed session wrote after its checkpoint are gone from the JSONL and
never reach ``history``, and the run writes those updates again. A logger that keeps its
own files rebuilds them from ``history``, so no update is ever held twice.

A new backend (W&B, MLflow, ...) is a class with these four methods, registered with
:func:`register_logger` or through the ``offbench.loggers`` entry point group; the train
loop does not change. The logger choice changes no number, so it is recorded nowhere in a
run's config or checkpoint: a run may be resumed with other loggers.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import socket
import time
from collections.abc import Iterable
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Protocol

from offbench.errors import OffbenchError, UnknownIdError, did_you_mean
from offbench.fs import atomic_write, make_dirs
from offbench.runs import TB_DIR, History

JSONL = "jsonl"  # the built-in logger: the run files themselves (offbench.runs)

class Logger(Protocol):
    """What a logger implements (see the module's docstring for when each is called)."""

    def open(self, run_dir: Path, provenance: dict[str, Any], history: History) -> None: ...

    def write_metrics(self, update: int, record: dict[str, Any]) -> None: ...

    def write_eval(self, update: int, record: dict[str, Any]) -> None: ...

    def close(self) -> None: ...


_REGISTRY: dict[str, type | None] = {JSONL: None}


def register_logger(name: str, cls: type) -> type:
    """Make ``cls`` (a :class:`Logger` class) available as ``--logger NAME`` / ``logger=``."""
    missing = [m for m in ("open", "write_metrics", "write_eval", "close")
               if not callable(getattr(cls, m, None))]
    if not isinstance(cls, type) or missing or name == JSONL:
        raise TypeError(f"logger {name!r}: need a class with open, write_metrics, write_eval "
                        f"and close (missing {', '.join(missing) or 'a class'})")
    _REGISTRY[name] = cls
    return cls


def _plugins() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group="offbench.loggers")}


def logger_names() -> list[str]:
    return sorted({*_REGISTRY, *_plugins()})


def resolve_loggers(choice: str | type | Iterable[str | type] | None) -> tuple[type, ...]:
    """The logger classes of ``--logger`` values (names, comma lists or classes), without
    ``jsonl`` (always on). Each is built once here, so a missing package or an unknown
    name fails before any work starts."""
    items = [choice] if isinstance(choice, str | type) else list(choice or [])
    names = [p.strip() for x in items if isinstance(x, str) for p in x.split(",") if p.strip()]
    classes = [x for x in items if isinstance(x, type)]
    for name in dict.fromkeys(names):
        cls = _REGISTRY.get(name)
        if name not in _REGISTRY:
            plugin = _plugins().get(name)
            if plugin is None:
                raise UnknownIdError(
                    f"unknown logger '{name}'.{did_you_mean(name, logger_names())} Known: "
                    f"{', '.join(logger_names())}")
            cls = register_logger(name, plugin.load())
        if cls is not None:
            classes.append(cls)
    classes = list(dict.fromkeys(classes))
    for cls in classes:
        cls()  # a logger whose package is missing raises its one line here
    return tuple(classes)


class TensorBoardLogger:
    """Each seed's records as TensorBoard scalars in ``<run_dir>/tb/``, one event file.

    Tags: ``train/<metric>`` and ``pretrain/<metric>`` at each log point, ``eval/mean_return``
    and ``eval/normalized`` at each evaluation, and the run's config file as text.
    Values are float32 (TensorBoard's ``simple_value``); the JSONL keeps full precision.

    On open the event file is rewritten from ``history`` (the JSONL up to now), replacing
    any earlier file: a resumed run or a seed continued by another worker never holds an
    update twice, so no reader's handling of repeated steps is relied on. (A TensorBoard
    already showing the replaced file sees the new one restart at a lower step and drops
    its later points per tag, TensorBoard's own rule for restarted runs.) Writes are
    synchronous, one flush per record: no writer thread, so forked workers are safe.
    """

    def __init__(self) -> None:
        try:
            from tensorboard.compat.proto import event_pb2, summary_pb2  # noqa: F401  # lazy: optional extra offbench[tensorboard]
            from tensorboard.summary.writer.record_writer import RecordWriter  # noqa: F401  # lazy: optional extra offbench[tensorboard]
        except ImportError:
            raise OffbenchError(
                "--logger tensorboard needs the tensorboard package: "
                "pip install 'offbench[tensorboard]'") from None
        self._file = None

    def open(self, run_dir: Path, provenance: dict[str, Any], history: History) -> None:
        folder = Path(run_dir) / TB_DIR
        if folder.exists() and not folder.is_dir():
            raise OffbenchError(
                f"{folder} is a file, not a folder; move it away (--logger tensorboard "
                "writes its event files there) or drop --logger tensorboard")
        with _writing(folder):
            self._open(folder, provenance, history)

    def _open(self, folder: Path, provenance: dict[str, Any], history: History) -> None:
        from tensorboard.compat.proto import event_pb2  # lazy: optional extra offbench[tensorboard]

        make_dirs(folder)
        old = [p for p in folder.iterdir() if "tfevents" in p.name]
        name = f"events.out.tfevents.{int(time.time()):010d}.{socket.gethostname()}.offbench"
        events = [event_pb2.Event(wall_time=time.time(), file_version="brain.Event:2"),
                  self._text("config", json.dumps(provenance, indent=2, sort_keys=True))]
        events += [e for r in history.metrics for e in self._metric_events(r)]
        events += [e for r in history.evals for e in self._eval_events(r)]
        atomic_write(folder / name, b"".join(self._framed(e) for e in events))
        for path in old:  # the new file holds all they held
            if path.name != name:
                path.unlink(missing_ok=True)
        self._file = open(folder / name, "ab")  # noqa: SIM115 - held until close()

    def write_metrics(self, update: int, record: dict[str, Any]) -> None:
        self._append(self._metric_events(record))

    def write_eval(self, update: int, record: dict[str, Any]) -> None:
        self._append(self._eval_events(record))

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def _append(self, events: list) -> None:
        with _writing(Path(self._file.name)):
            self._file.write(b"".join(self._framed(e) for e in events))
            self._file.flush()  # a live `tensorboard --logdir` sees each point at once

    @staticmethod
    def _framed(event) -> bytes:
        """One TFRecord (length, CRCs, payload), as TensorBoard's own RecordWriter frames it."""
        from tensorboard.summary.writer.record_writer import (  # lazy: optional extra offbench[tensorboard]
            RecordWriter,
        )

        buf = io.BytesIO()
        RecordWriter(buf).write(event.SerializeToString())
        return buf.getvalue()

    @staticmethod
    def _scalars(step: int, values: dict[str, float]):
        from tensorboard.compat.proto import (  # lazy: optional extra offbench[tensorboard]
            event_pb2,
            summary_pb2,
        )

        summary = summary_pb2.Summary(value=[
            summary_pb2.Summary.Value(tag=tag, simple_value=float(v))
            for tag, v in values.items()])
        return event_pb2.Event(wall_time=time.time(), step=step, summary=summary)

    def _metric_events(self, record: dict[str, Any]) -> list:
        prefix = record.get("phase") or "train"
        values = {f"{prefix}/{k}": v for k, v in record.items()
                  if k not in ("update", "phase") and isinstance(v, int | float)}
        return [self._scalars(record["update"], values)] if values else []

    def _eval_events(self, record: dict[str, Any]) -> list:
        values = {f"eval/{k}": record[k] for k in ("mean_return", "normalized")
                  if record.get(k) is not None}
        return [self._scalars(record["update"], values)]

    @staticmethod
    def _text(tag: str, text: str):
        from tensorboard.compat.proto import (  # lazy: optional extra offbench[tensorboard]
            event_pb2,
            summary_pb2,
            tensor_pb2,
            tensor_shape_pb2,
            types_pb2,
        )

        meta = summary_pb2.SummaryMetadata(
            plugin_data=summary_pb2.SummaryMetadata.PluginData(plugin_name="text"))
        tensor = tensor_pb2.TensorProto(dtype=types_pb2.DT_STRING,
                                        tensor_shape=tensor_shape_pb2.TensorShapeProto(),
                                        string_val=[text.encode()])
        value = summary_pb2.Summary.Value(tag=tag, metadata=meta, tensor=tensor)
        return event_pb2.Event(wall_time=time.time(), step=0,
                               summary=summary_pb2.Summary(value=[value]))


@contextlib.contextmanager
def _writing(where: Path):
    """An event file that cannot be written (a full disk, a read-only folder) is one line
    naming it; the JSONL already holds the record, so a --resume loses nothing."""
    try:
        yield
    except OSError as exc:
        fix = ("free some disk space" if exc.errno in (errno.ENOSPC, errno.EDQUOT)
               else "check that path")
        raise OffbenchError(
            f"--logger tensorboard cannot write {where} ({exc.strerror or type(exc).__name__}"
            f"); {fix} and continue with --resume, or drop --logger tensorboard") from None


register_logger("tensorboard", TensorBoardLogger)
