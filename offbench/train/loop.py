"""The one train loop every agent shares: sample, update, and hand the rest to a run group.

Batches are gathered on the device from tensors loaded once; metrics stay on the device
and are averaged into floats only at log points, so an update never waits on the host.
Batch indices come from a dedicated, checkpointed ``torch.Generator`` per seed: a run
resumed from its last checkpoint replays exactly the batches the uninterrupted run would.

The loop always trains a stack (:mod:`offbench.agents.batched`): one seed is a stack of
one, and a seed's numbers are the same in any stack. Folders, logs, evaluations records
and checkpoints belong to :class:`offbench.train.runs.RunGroup`; which seeds train
together and in which process is :mod:`offbench.train.seeds`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from offbench.agents import get_algo
from offbench.agents.base import Transitions
from offbench.agents.batched import stacked_agent
from offbench.data.integrity import check_dataset
from offbench.envs.evaluate import (
    env_id_of,
    env_kwargs_of,
    eval_seed,
    evaluate_stacked,
    make_eval_env,
)
from offbench.errors import OffbenchError
from offbench.train.precision import autocast, check_supported
from offbench.train.protocol import RunProtocol
from offbench.train.runs import RunGroup, provenance


def check_trainable(dataset) -> None:
    """What training needs: Discrete actions, some transitions, and a dataset that passes
    the one content check (a dataset built in memory has not been through a load)."""
    if not isinstance(dataset.action_space, gym.spaces.Discrete):
        raise OffbenchError(
            f"dataset {dataset.id} has action space {dataset.action_space}, not Discrete; "
            "offbench agents are for discrete actions only"
        )
    if len(dataset) == 0:
        raise OffbenchError(f"dataset {dataset.id} holds no transitions")
    check_dataset(dataset)


def train(algo: str, dataset, config, run_dir: str | Path, protocol: RunProtocol | None = None,
          *, resume: bool = False, overwrite: bool = False, quiet: bool = False
          ) -> dict[str, Any]:
    """Train ``algo`` offline on ``dataset`` with ``config``; returns the run's summary.

    Writes the run files (see :mod:`offbench.train.runs`) into ``run_dir``. With
    ``resume`` it continues from the last checkpoint there (a complete run is returned
    as it is); without it an existing run is refused unless ``overwrite``.
    """
    return train_stacked(algo, dataset, [config], [run_dir], protocol, resume=resume,
                         overwrite=overwrite, quiet=quiet)[0]


def train_stacked(algo, dataset, configs: list, run_dirs: list[str | Path],
                  protocol: RunProtocol | None = None, *, resume: bool = False,
                  overwrite: bool = False, quiet: bool = False, lock: bool = True
                  ) -> list[dict[str, Any]]:
    """:func:`train` for several seeds as one stacked model; one run folder each.

    ``configs`` differ only in ``seed``; when resuming, every run must stand at the same
    checkpoint (``run_seeds`` groups them so). ``lock=False``: the caller holds the locks.
    """
    agent_cls = get_algo(algo) if isinstance(algo, str) else algo
    protocol = protocol or RunProtocol.of_config(configs[0])
    check_trainable(dataset)
    env_id, started = env_id_of(dataset), time.perf_counter()
    group = RunGroup(algo, configs, run_dirs, protocol, resume=resume, overwrite=overwrite,
                     lock=lock)
    with group:
        if group.complete:
            return group.summaries()
        config = configs[0]
        device = getattr(config, "device", "cpu")
        check_supported(protocol.precision, device)
        torch.set_num_threads(max(1, int(getattr(config, "threads", 1))))
        # Adam's second moments turn denormal after a few hundred updates and slow its
        # kernels ~10x on CPU; flushing them to zero changes no result that matters.
        torch.set_flush_denormal(True)
        torch.manual_seed(config.seed)
        data = Transitions.from_dataset(dataset, device)
        stack = stacked_agent(agent_cls, configs, data.obs.shape[1], dataset.num_actions)
        generators = [torch.Generator(device=device).manual_seed(c.seed) for c in configs]
        if group.resumed:
            stack.load_seed_states(group.restore(generators))
        else:
            group.begin([provenance(algo, agent_cls, c, protocol, dataset, env_id)
                         for c in configs])
            _pretrain(stack.agent, data, generators, group)
        envs = make_eval_env(env_id, protocol.eval_episodes * len(configs),
                              **env_kwargs_of(dataset))
        try:
            _optimise(stack, data, generators, group, envs, dataset, quiet)
        finally:
            envs.close()
        return group.finish(dataset, time.perf_counter() - started)


def _pretrain(agent, data: Transitions, generators: list, group: RunGroup) -> None:
    pretrain = getattr(agent, "pretrain", None)
    if not callable(pretrain):
        return
    t = time.perf_counter()
    with autocast(group.protocol.precision, agent.config.device):
        metrics = pretrain(data, generators) or {}
    group.times["pretrain"] = time.perf_counter() - t
    group.log(0, _records(metrics, 1, len(generators)), phase="pretrain")


def _optimise(stack, data: Transitions, generators: list, group: RunGroup, envs, dataset,
              quiet: bool) -> None:
    """Updates from the group's start to the protocol's end, with logs, evals, checkpoints."""
    protocol, agent, n = group.protocol, stack.agent, group.protocol.num_updates
    seeds = [eval_seed(c.seed) for c in group.configs]
    batch_size = group.configs[0].batch_size
    precision, device = protocol.precision, group.configs[0].device
    sums: dict[str, Any] = {}
    with _progress(quiet) as bar:
        task = bar.add_task(f"{group.algo} seeds {','.join(str(c.seed) for c in group.configs)}",
                            total=n, completed=group.start, ups="-", last_eval="-")
        tick, tick_u = time.perf_counter(), group.start
        for u in range(group.start + 1, n + 1):
            with autocast(precision, device):
                metrics = agent.update(data.sample(batch_size, generators))
            for k, v in metrics.items():
                sums[k] = sums[k] + v if k in sums else v
            is_eval = u % protocol.eval_every == 0 or u == n
            if not (is_eval or u % protocol.log_every == 0):
                continue
            group.log(u, _records(sums, u - tick_u, len(generators)))
            sums, now = {}, time.perf_counter()
            group.times["train"] += now - tick
            fields = {"ups": f"{(u - tick_u) / max(now - tick, 1e-9):.0f}"}
            if is_eval:
                means = group.record_eval(u, evaluate_stacked(agent, envs, seeds),
                                          dataset.normalize_score)
                group.times["eval"] += time.perf_counter() - now
                group.checkpoint(u, stack.seed_states(), generators)
                fields["last_eval"] = "/".join(f"{m:.1f}" for m in means)
            bar.update(task, completed=u, **fields)
            tick, tick_u = time.perf_counter(), u


def _records(sums: dict[str, Any], count: int, size: int) -> list[dict[str, float]]:
    """Each seed's metrics averaged over the interval, read from the device in one sync."""
    if not sums:
        return [{} for _ in range(size)]
    table = (torch.stack([torch.as_tensor(v).double().reshape(size) for v in sums.values()])
             / count).tolist()
    return [{k: row[i] for k, row in zip(sums, table, strict=True)} for i in range(size)]


def _progress(quiet: bool) -> Progress:
    console = Console(stderr=True)
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[ups]} upd/s"), TextColumn("eval {task.fields[last_eval]}"),
        TimeElapsedColumn(), console=console, disable=quiet or not console.is_terminal,
    )
