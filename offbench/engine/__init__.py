"""The execution layer under ``offbench eval`` and ``offbench sweep``: tasks on workers.

It knows tasks, workers and events, nothing about algorithms or runs. :mod:`core`: a
:class:`Task` (an id, a module-level function and its arguments), the :class:`Event` a
backend reports, the :class:`Backend` protocol, and :class:`Runner` (the queue and the
retries). :mod:`process`: what every worker process does at start-up (one thread, die
with the parent, Ctrl-C left to the parent). :mod:`local`: the local backend, worker
processes on this machine. :mod:`ray`: the Ray backend, actors on a cluster (optional:
``offbench[ray]``; not imported here, import it when asked for Ray). The layer sits just
above ``errors`` and imports nothing else of offbench.
"""

from __future__ import annotations

from offbench.engine.core import Backend, Event, Runner, Task, error_line, exit_text
from offbench.engine.local import LocalBackend, start_method
from offbench.engine.process import exit_if_orphaned, parent_pid

__all__ = ["Backend", "Event", "LocalBackend", "Runner", "Task", "error_line",
           "exit_if_orphaned", "exit_text", "parent_pid", "start_method"]
