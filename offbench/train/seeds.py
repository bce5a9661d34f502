"""`offbench eval --seeds`: which seeds train together, in which process.

Seeds are spread over worker processes and, within a worker, stacked into one model
when the agent can stack. A seed's numbers do not depend on either choice, so the
defaults may follow the machine's cores. Workers die with their parent.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from offbench.agents import get_algo, spec
from offbench.errors import InvalidInputError
from offbench.train import runs
from offbench.train.protocol import RunProtocol, check_memory, check_seed_count

# Below this many seed-updates a worker's start-up (importing torch, ~2-3 s) costs more
# than a second core saves, so small runs stay in one process.
WORKER_MIN_SEED_UPDATES = 20_000
_PR_SET_PDEATHSIG = 1


def available_cores() -> int:
    """CPU cores this process may run on (the affinity mask, not the machine's total)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def plan_workers(num_seeds: int, num_updates: int, can_stack: bool,
                 workers: int | None = None, stack_seeds: bool | None = None
                 ) -> tuple[int, bool]:
    """(worker processes, stack seeds within each) for ``offbench eval --seeds``.

    Default: one single-thread worker per core when the budget amortizes a worker's
    start-up, and the seeds of each worker stacked into one model when the agent can.
    """
    if stack_seeds is None:
        stack_seeds = can_stack
    if stack_seeds and not can_stack:
        raise InvalidInputError("--stack-seeds on: this agent cannot stack seeds (it sets "
                                "no stackable = True); use --workers instead")
    if workers is None:
        big = num_seeds * num_updates >= WORKER_MIN_SEED_UPDATES
        workers = min(available_cores(), num_seeds) if big else 1
    if workers < 1:
        raise InvalidInputError(f"--workers must be a positive integer, got {workers}")
    return max(1, min(workers, num_seeds)), stack_seeds


def _groups(paths: dict[int, Path], stack: bool, resume: bool) -> list[list[int]]:
    """Stacks of seeds standing at the same checkpoint (or all fresh); one seed each if not."""
    groups: dict[Any, list[int]] = {}
    for seed, path in paths.items():
        key: Any = seed
        if stack:
            key = (resume and runs.resume_point(path)) or "fresh"
        groups.setdefault(key, []).append(seed)
    return list(groups.values())


def _train_seeds(algo: str, dataset, config, protocol: RunProtocol, seeds: list[int], out, *,
                 stack_seeds: bool, resume: bool, overwrite: bool, quiet: bool
                 ) -> list[dict[str, Any]]:
    """This process's seeds; the caller holds their folders' locks."""
    from offbench.train.loop import train_stacked

    paths = {s: runs.run_path(out, dataset.id, algo, s) for s in seeds}
    summaries = {}
    for group in _groups(paths, stack_seeds, resume):
        configs = [dataclasses.replace(config, seed=s) for s in group]
        results = train_stacked(algo, dataset, configs, [paths[s] for s in group], protocol,
                                resume=resume, overwrite=overwrite, quiet=quiet, lock=False)
        for s, summary in zip(group, results, strict=True):
            summaries[s] = {**summary, "run_dir": str(paths[s])}
    return [summaries[s] for s in seeds]


def _worker_init(parent: int) -> None:
    """Die with the parent: a SIGKILLed ``offbench eval`` must not leave trainers behind."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass  # not Linux: the parent-pid check at each log point remains
    runs._PARENT_PID = parent
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


def _worker(algo: str, dataset_id: str, config, protocol, seeds: list[int], out,
            kwargs: dict) -> list[dict[str, Any]]:
    from offbench.data import load_dataset

    return _train_seeds(algo, load_dataset(dataset_id), config, protocol, seeds, out,
                        **kwargs)


def run_seeds(
    algo: str,
    dataset_id: str,
    seeds: list[int],
    out: str | Path = "runs",
    overrides: dict[str, Any] | None = None,
    *,
    protocol: RunProtocol | None = None,
    resume: bool = False,
    overwrite: bool = False,
    quiet: bool = False,
    workers: int | None = None,
    stack_seeds: bool | None = None,
) -> list[dict[str, Any]]:
    """``offbench eval``: one run per seed of ``algo`` on ``dataset_id`` under ``out``.

    ``overrides`` may hold the protocol's keys (``num_updates``, ``eval_every``, ...) when
    no ``protocol`` is given. Everything a user can get wrong (algo, options, bounds, out,
    dataset, a folder in use) is checked before the first update. Returns each seed's
    summary with ``run_dir``.
    """
    from offbench.agents import make_config
    from offbench.data import catalog_entries, load_dataset
    from offbench.train.loop import check_trainable
    from offbench.train.precision import check_supported

    check_seed_count(seeds)
    split, agent_over = RunProtocol.split(overrides)
    protocol = protocol or split
    agent_cls = get_algo(algo)
    config = protocol.apply_to(make_config(agent_cls, agent_over))
    check_supported(protocol.precision, getattr(config, "device", "cpu"))
    runs.ensure_writable(out)
    dataset = load_dataset(dataset_id, download=dataset_id in catalog_entries())
    check_trainable(dataset)
    n_workers, stack = plan_workers(len(seeds), protocol.num_updates, spec(algo).stackable,
                                    workers, stack_seeds)
    obs_dim = int(dataset.observations.reshape(len(dataset), -1).shape[1])
    check_memory(config, obs_dim, dataset.num_actions, len(dataset),
                 -(-len(seeds) // n_workers) if stack else 1)
    kwargs = {"stack_seeds": stack, "resume": resume, "overwrite": overwrite, "quiet": quiet}
    with runs.locked([runs.run_path(out, dataset.id, algo, s) for s in seeds]):
        if n_workers == 1:
            return _train_seeds(algo, dataset, config, protocol, seeds, out, **kwargs)
        return _in_workers(algo, dataset.id, config, protocol, seeds, out, n_workers, kwargs)


def _in_workers(algo, dataset_id, config, protocol, seeds, out, n_workers, kwargs):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    chunks = [seeds[i::n_workers] for i in range(n_workers)]
    kwargs = {**kwargs, "quiet": True}  # several bars from several processes would interleave
    # spawn, not fork: a forked child inherits torch's thread pools in an unknown state.
    with ProcessPoolExecutor(n_workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_worker_init, initargs=(os.getpid(),)) as ex:
        futures = [ex.submit(_worker, algo, dataset_id, config, protocol, chunk, out, kwargs)
                   for chunk in chunks]
        by_seed = {s["seed"]: s for fut in futures for s in fut.result()}
    return [by_seed[s] for s in seeds]
