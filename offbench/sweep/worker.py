"""A sweep worker, whatever the backend: its set-up, and a cell as an engine task.

Imported by the local backend's fork server (so forked workers inherit torch and the
training code already imported). :func:`setup` runs once per worker (a local process or
a Ray actor) after the engine's own start-up (one thread, death with the parent): the
spared ``torch._dynamo`` import and the per-process dataset cache.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import torch  # noqa: F401 - imported once here, inherited by forked workers

import offbench.train.loop  # noqa: F401
import offbench.train.seeds  # noqa: F401
from offbench.engine import Task as EngineTask
from offbench.sweep.cells import Result, Task, cache_datasets, clear_stale_scratch, run_cell
from offbench.train.loop import skip_dynamo_import

# The driver's settings a cell must see (store, remote, test hooks): a worker forked from
# the fork server, or a Ray actor, has the environment of its own start, so each task
# brings them.
_ENV_PREFIXES = ("OFFBENCH_", "MINARI_")


def task_env() -> dict[str, str]:
    """The driver's settings to send with a task."""
    return {k: v for k, v in os.environ.items() if k.startswith(_ENV_PREFIXES)}


def apply_env(env: dict[str, str]) -> None:
    """In the worker: the driver's settings for this task, and none left over from an
    earlier one."""
    for name in [n for n in os.environ if n.startswith(_ENV_PREFIXES) and n not in env]:
        del os.environ[name]
    os.environ.update(env)


def setup() -> None:
    """Once per worker, local or Ray (the engine has started it)."""
    skip_dynamo_import()
    cache_datasets()
    clear_stale_scratch()  # in /dev/shm and the temp folder: either may hold a dead one's


def cell_task(task: Task) -> EngineTask:
    """A cell as an engine task, with the driver's settings as they are now."""
    return EngineTask(task.cell.key, run_cell_task, (task, task_env()))


def run_cell_task(task: Task, env: dict[str, str],
                  report: Callable[[dict[str, Any]], None]) -> Result:
    """In a worker: one cell under the driver's settings."""
    apply_env(env)
    return run_cell(task, report)
