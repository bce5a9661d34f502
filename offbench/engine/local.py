"""The local backend: worker processes on this machine, one task at a time each.

A worker starts with :func:`offbench.engine.process.start_worker` (one thread, dies with
its parent), runs the caller's ``init`` once, says it is ready, then runs the tasks it is
sent over its pipe and reports their events back until told to stop; a pipe the parent
closed ends it too. A worker that dies is noticed through its process sentinel: its task
fails with ``died`` set (the runner retries it) and, with ``respawn``, a fresh worker
takes its place.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import wait

from offbench.engine.core import Event, Task, error_line, exit_text
from offbench.engine.process import start_worker
from offbench.errors import OffbenchError


def start_method(preferred: str) -> str:
    """``preferred`` (``fork``, ``forkserver``) where this platform has it, else spawn.
    fork: a worker inherits the parent's imports and loaded data, but must start before
    the parent runs a thread; forkserver: forked from a single-threaded server that
    imported the preloaded modules once, so safe at any time."""
    return preferred if preferred in multiprocessing.get_all_start_methods() else "spawn"


class _Worker:
    def __init__(self, ctx, wid: int, target_args: tuple) -> None:
        self.wid, self.task = wid, None
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, wid, *target_args), daemon=True,
                                name=f"offbench-worker-{wid}")
        self.started = time.time()  # wall clock: the worker's ready time is its own
        self.proc.start()
        child.close()
        self.ready_s: float | None = None  # start-up seconds, once it says it is ready


class LocalBackend:
    """``workers`` processes started by ``method`` (:func:`start_method`); each runs
    ``init(*init_args)`` once (``init_args`` are inherited, not pickled, under fork).
    ``preload``: modules a fork server imports once. ``respawn``: replace a dead worker
    (off when new forks are unsafe: a fork after the parent started threads).
    ``noun`` names a task in a dead worker's error; ``startup_error`` (with ``{how}``)
    is raised when three workers in a row die before they are ready."""

    def __init__(self, workers: int, method: str = "forkserver", *, init: Callable | None = None,
                 init_args: tuple = (), preload: tuple[str, ...] = (), threads: int | None = 1,
                 respawn: bool = True, noun: str = "task",
                 startup_error: str = "workers die at start-up ({how})") -> None:
        self.slots = max(1, workers)
        self._ctx = multiprocessing.get_context(start_method(method))
        if self._ctx.get_start_method() == "forkserver" and preload:
            self._ctx.set_forkserver_preload(list(preload))
        forked = self._ctx.get_start_method() == "fork"
        self._args = (os.getpid(), forked, threads, init, init_args)
        self._respawn, self._noun, self._startup_error = respawn, noun, startup_error
        self._next, self._stillborn = 0, 0
        self._workers = [self._spawn() for _ in range(self.slots)]

    def _spawn(self) -> _Worker:
        self._next += 1
        return _Worker(self._ctx, self._next, self._args)

    @property
    def startup_s(self) -> list[float]:
        """Each live worker's start-up time (from start to ready), as measured."""
        return [w.ready_s for w in self._workers if w.ready_s is not None]

    @property
    def pids(self) -> list[int]:
        return [w.proc.pid for w in self._workers]

    def submit(self, task: Task) -> None:
        worker = next(w for w in self._workers if w.task is None)
        worker.task = task.id
        try:
            worker.conn.send(task)
        except OSError:
            pass  # it just died: poll sees the sentinel and reports the task failed

    def poll(self, timeout: float) -> list[Event]:
        conns = {w.conn: w for w in self._workers}
        sentinels = {w.proc.sentinel: w for w in self._workers}
        events: list[Event] = []
        for ready in wait([*conns, *sentinels], timeout) if conns else []:
            if ready in conns:
                events += self._receive(conns[ready])
        for w in list(self._workers):
            if not w.proc.is_alive():
                events += self._receive(w)  # what it said before it died
                events += self._bury(w)
        return events

    def _receive(self, worker: _Worker) -> list[Event]:
        events = []
        while not worker.conn.closed and worker.conn.poll():
            try:
                msg = worker.conn.recv()
            except (EOFError, OSError):
                break
            if isinstance(msg, tuple) and msg[0] == "ready":
                worker.ready_s = msg[2] - worker.started
                continue
            if msg.kind in ("done", "failed"):
                worker.task = None
            events.append(msg)
        return events

    def _bury(self, worker: _Worker) -> list[Event]:
        """A dead worker: its task (if any) failed; a fresh worker may take its place.
        Workers that die before they are ready are a broken set-up, not a bad task."""
        code = worker.proc.exitcode
        how = exit_text(code)
        self._stillborn = 0 if worker.ready_s is not None else self._stillborn + 1
        if self._stillborn >= 3:
            raise OffbenchError(self._startup_error.format(how=how))
        events = [Event("failed", worker.task, f"worker {worker.proc.pid} died ({how}) "
                        f"while running this {self._noun}", died=True, exitcode=code)
                  ] if worker.task is not None else []
        worker.conn.close()
        i = self._workers.index(worker)
        if self._respawn:
            self._workers[i] = self._spawn()
        else:
            del self._workers[i]
            self.slots -= 1
        return events

    def close(self) -> None:
        """Stop every worker: idle ones are told to leave, busy ones terminated."""
        for w in self._workers:
            try:
                w.conn.send(None)
            except OSError:
                pass
            if w.task is not None and w.proc.is_alive():
                w.proc.terminate()
        for w in self._workers:
            w.proc.join(2)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join(2)
            w.conn.close()


def send(conn, message) -> None:
    """Send to the parent; if it is gone, leave quietly (the task's files are whole at
    every point it reports from)."""
    try:
        conn.send(message)
    except (BrokenPipeError, ConnectionResetError, EOFError):
        os._exit(0)


def _serve(conn, wid: int, creator: int, forked: bool, threads: int | None,
           init: Callable | None, init_args: tuple) -> None:
    """A worker's life: set up once, then run tasks until told to stop (or orphaned)."""
    start_worker(creator, forked, threads)
    if init is not None:
        init(*init_args)
    send(conn, ("ready", os.getpid(), time.time()))
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            os._exit(0)
        if task is None:
            return
        send(conn, Event("started", task.id, wid))
        send(conn, _run(task, lambda data, i=task.id: send(conn, Event("progress", i, data))))


def _run(task: Task, report: Callable) -> Event:
    try:
        return Event("done", task.id, task.fn(*task.args, report=report))
    except KeyboardInterrupt:
        os._exit(130)
    except BaseException as exc:  # noqa: BLE001 - every failure goes to the parent
        try:
            pickle.dumps(exc)
        except Exception:  # noqa: BLE001 - an unpicklable error still sends its line
            exc_sent = None
        else:
            exc_sent = exc
        return Event("failed", task.id, error_line(exc), error=exc_sent,
                     detail=traceback.format_exc())
