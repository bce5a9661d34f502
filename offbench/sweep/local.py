"""The local backend: persistent worker processes on this machine, one per core.

Workers are forked from a fork server that imported torch and the training code once,
so a worker starts in a fraction of a second, and each keeps its loaded datasets across
cells. One torch thread per worker (the cores are the parallelism). A worker dies with
the driver (the fork server exits when the driver does, and PR_SET_PDEATHSIG kills the
worker then); a worker that dies mid-cell is noticed through its process sentinel, its
cell reported failed (the driver retries it) and the worker replaced.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from multiprocessing.connection import wait

from offbench.errors import OffbenchError
from offbench.sweep.backend import Event, error_line
from offbench.sweep.cells import Task, run_cell
from offbench.sweep.worker import apply_env, setup, task_env
from offbench.train.seeds import available_cores

_PRELOAD = ["offbench.sweep.worker"]


class _Worker:
    def __init__(self, ctx, wid: int) -> None:
        self.wid, self.key = wid, None
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, wid), daemon=True,
                                name=f"offbench-sweep-{wid}")
        self.started = time.time()  # wall clock: the worker's ready time is its own
        self.proc.start()
        child.close()
        self.ready_s: float | None = None  # start-up seconds, once it says it is ready


class LocalBackend:
    """``workers`` processes (default: the cores this process may use)."""

    def __init__(self, workers: int | None = None) -> None:
        self.slots = max(1, workers or available_cores())
        self._ctx = multiprocessing.get_context(_start_method())
        if self._ctx.get_start_method() == "forkserver":
            self._ctx.set_forkserver_preload(_PRELOAD)
        self._next, self._stillborn = 0, 0
        self._workers = [self._spawn() for _ in range(self.slots)]

    def _spawn(self) -> _Worker:
        self._next += 1
        return _Worker(self._ctx, self._next)

    @property
    def startup_s(self) -> list[float]:
        """Each live worker's start-up time (from start to ready), as measured."""
        return [w.ready_s for w in self._workers if w.ready_s is not None]

    def submit(self, task: Task) -> None:
        worker = next(w for w in self._workers if w.key is None)
        worker.key = task.cell.key
        try:
            worker.conn.send((task, task_env()))
        except OSError:
            pass  # it just died: poll sees the sentinel and reports the cell failed

    def poll(self, timeout: float) -> list[Event]:
        conns = {w.conn: w for w in self._workers}
        sentinels = {w.proc.sentinel: w for w in self._workers}
        events: list[Event] = []
        for ready in wait([*conns, *sentinels], timeout):
            if ready in conns:
                events += self._receive(conns[ready])
        for i, w in enumerate(self._workers):
            if not w.proc.is_alive():
                events += self._receive(w)  # what it said before it died
                events += self._replace(i, w)
        return events

    def _receive(self, worker: _Worker) -> list[Event]:
        events = []
        while worker.conn.poll():
            try:
                msg = worker.conn.recv()
            except (EOFError, OSError):
                break
            if isinstance(msg, tuple) and msg[0] == "ready":
                worker.ready_s = msg[2] - worker.started
                continue
            if msg.kind in ("done", "failed"):
                worker.key = None
            events.append(msg)
        return events

    def _replace(self, i: int, worker: _Worker) -> list[Event]:
        """A dead worker: its cell (if any) failed; a fresh worker takes its place.
        Workers that die before they are ready are a broken set-up, not a bad cell."""
        code = worker.proc.exitcode
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        self._stillborn = 0 if worker.ready_s is not None else self._stillborn + 1
        if self._stillborn >= 3:
            raise OffbenchError(f"sweep workers die at start-up ({how}); run one cell with "
                                "`offbench eval` to see why")
        events = [Event("failed", worker.key, f"worker {worker.proc.pid} died ({how}) "
                        "while running this cell")] if worker.key else []
        worker.conn.close()
        self._workers[i] = self._spawn()
        return events

    def close(self) -> None:
        for w in self._workers:
            try:
                w.conn.send(None)
            except OSError:
                pass
        for w in self._workers:
            w.proc.join(2)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(2)
            w.conn.close()


def _start_method() -> str:
    """forkserver where there is one (Linux): a replacement worker is forked from a
    single-threaded server that already imported torch, never from the driver, whose
    live display runs a thread."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() \
        else "spawn"


def _send(conn, message) -> None:
    """Send to the driver; if it is gone, leave quietly (the partials on disk are whole)."""
    try:
        conn.send(message)
    except (BrokenPipeError, ConnectionResetError, EOFError):
        os._exit(0)


def _serve(conn, wid: int) -> None:
    """A worker's life: set up once, then run cells until told to stop (or orphaned)."""
    setup()
    _send(conn, ("ready", os.getpid(), time.time()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the driver is gone
            os._exit(0)
        if msg is None:
            return
        task, env = msg
        apply_env(env)
        key = task.cell.key
        _send(conn, Event("started", key, wid))
        try:
            result = run_cell(task, lambda event, k=key: _send(conn, Event("progress", k, event)))
            _send(conn, Event("done", key, result))
        except KeyboardInterrupt:
            os._exit(130)
        except BaseException as exc:  # noqa: BLE001 - every failure goes to the driver
            _send(conn, Event("failed", key, error_line(exc)))


__all__ = ["LocalBackend"]
