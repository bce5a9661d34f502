"""The one train loop every agent shares: sample, update, and hand the rest to a run group.

Batches are gathered on the device from tensors loaded once; metrics stay on the device
and are averaged into floats only at log points, so an update never waits on the host.
Batch indices come from a dedicated, checkpointed ``torch.Generator`` per seed: a run
resumed from its last checkpoint replays exactly the batches the uninterrupted run would.

The loop always trains a stack (:mod:`offbench.agents.batched`): one seed is a stack of
one, and a seed's numbers are the same in any stack. Folders, logs, evaluations records
and checkpoints belong to :class:`offbench.runs.RunGroup`; which seeds train
together and in which process is :mod:`offbench.train.seeds`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

from offbench.agents import get_algo
from offbench.agents.base import Transitions
from offbench.agents.batched import stacked_agent
from offbench.agents.config import check_encoder
from offbench.data.integrity import check_dataset
from offbench.envs.evaluate import (
    env_id_of,
    env_kwargs_of,
    eval_seed,
    evaluate_stacked,
    make_eval_env,
)
from offbench.errors import DivergedError, OffbenchError
from offbench.runs import RunGroup, final_eval_record, provenance
from offbench.train import progress
from offbench.train.datasplit import training_data
from offbench.train.precision import autocast, check_supported
from offbench.train.protocol import RunProtocol

# Dataset observations the agent's Q-values are checked on at each evaluation.
PROBE_ROWS = 64


def check_trainable(dataset, config: Any = None) -> None:
    """What training needs: Discrete actions, some transitions, a dataset that passes the
    one content check (a dataset built in memory has not been through a load) and, given
    the agent ``config``, observations its encoder can read (conv needs images)."""
    if not isinstance(dataset.action_space, gym.spaces.Discrete):
        raise OffbenchError(
            f"dataset {dataset.id} has action space {dataset.action_space}, not Discrete; "
            "offbench agents are for discrete actions only"
        )
    if len(dataset) == 0:
        raise OffbenchError(f"dataset {dataset.id} holds no transitions")
    if config is not None:
        check_encoder(config, obs_shape(dataset))
    check_dataset(dataset)


def obs_shape(dataset) -> tuple[int, ...]:
    """One observation's shape, as the dataset's arrays hold it (an image's (H, W, C))."""
    return tuple(int(d) for d in dataset.observations.shape[1:])


def train(algo: str, dataset, config, run_dir: str | Path, protocol: RunProtocol | None = None,
          *, resume: bool = False, overwrite: bool = False, quiet: bool = False,
          loggers: tuple[type, ...] = ()) -> dict[str, Any]:
    """Train ``algo`` offline on ``dataset`` with ``config``; returns the run's summary.

    Writes the run files (see :mod:`offbench.runs`) into ``run_dir``. With
    ``resume`` it continues from the last checkpoint there (a complete run is returned
    as it is); without it an existing run is refused unless ``overwrite``.
    """
    return train_stacked(algo, dataset, [config], [run_dir], protocol, resume=resume,
                         overwrite=overwrite, quiet=quiet, loggers=loggers)[0]


def train_stacked(algo, dataset, configs: list, run_dirs: list[str | Path],
                  protocol: RunProtocol | None = None, *, resume: bool = False,
                  overwrite: bool = False, quiet: bool = False, lock: bool = True,
                  stop: int | None = None, report: progress.Reporter | None = None,
                  continuing: bool = False, loggers: tuple[type, ...] = ()
                  ) -> list[dict[str, Any]]:
    """:func:`train` for several seeds as one stacked model; one run folder each.

    ``configs`` differ only in ``seed``; when resuming, every run must stand at the same
    checkpoint (``run_seeds`` groups them so). ``lock=False``: the caller holds the locks.
    ``stop``: end at that update (an ``eval_every`` multiple) with a checkpoint and no
    summary, returning ``[]``; a later call with ``resume`` and ``continuing`` goes on from
    it as one session (a seed cut between two workers). ``report``: progress events
    (:mod:`offbench.train.progress`); by default one bar on a terminal unless ``quiet``.
    ``loggers``: logger classes besides the JSONL (:mod:`offbench.train.loggers`).
    """
    agent_cls = get_algo(algo) if isinstance(algo, str) else algo
    protocol = protocol or RunProtocol.of_config(configs[0])
    if stop is not None and not protocol.evaluates_at(stop):
        raise ValueError(f"stop={stop}: a piece ends at a checkpoint (every "
                         f"{protocol.eval_every} updates)")
    check_trainable(dataset, configs[0])
    env_id = env_id_of(dataset)
    group = RunGroup(algo, configs, run_dirs, protocol, dataset, resume=resume,
                     overwrite=overwrite, lock=lock, continuing=continuing, loggers=loggers)
    with group, _own_display(report, quiet, group, stop) as report:
        if group.complete:
            return group.summaries()
        stack, data, generators = _build(agent_cls, dataset, group)
        if not group.resumed:
            group.begin([provenance(algo, agent_cls, c, protocol, dataset, env_id)
                         for c in configs])
            _pretrain(stack.agent, data, generators, group, report)
        envs = make_eval_env(env_id, protocol.eval_episodes * len(configs),
                              **env_kwargs_of(dataset))
        try:
            report({"state": "training"})
            _optimise(stack, data, generators, group, envs, dataset, stop, report)
        finally:
            envs.close()
        if stop is not None and stop < protocol.num_updates:
            return []
        return group.finish(dataset, final_evaluation(stack.agent, group, dataset, env_id))


def _build(agent_cls, dataset, group: RunGroup):
    """The stacked agent, the dataset's tensors and the batch RNGs, restored if resumed."""
    config, configs = group.configs[0], group.configs
    device = getattr(config, "device", "cpu")
    check_supported(group.protocol.precision, device)
    torch.set_num_threads(max(1, int(getattr(config, "threads", 1))))
    # Adam's second moments turn denormal after a few hundred updates and slow its
    # kernels ~10x on CPU; flushing them to zero changes no result that matters.
    torch.set_flush_denormal(True)
    torch.manual_seed(config.seed)
    skip_dynamo_import()
    data = training_data(dataset, group.protocol, device)
    stack = stacked_agent(agent_cls, configs, data.obs.shape[1], dataset.num_actions,
                          obs_shape(dataset))
    generators = [torch.Generator(device=device).manual_seed(c.seed) for c in configs]
    if group.resumed:
        stack.load_seed_states(group.restore(generators))
    return stack, data, generators


def skip_dynamo_import() -> None:
    """Spare each trainer the ~3 s import of ``torch._dynamo`` that an optimizer's first
    ``add_param_group`` / ``state_dict`` call triggers only to wrap itself in
    ``torch._dynamo.disable``. offbench never compiles, so that wrapper changes nothing:
    this pre-fills the cache those methods look up (``fn.__dynamo_disable``) with the plain
    function. Torch versions with another wrapper are left alone."""
    probe = getattr(torch, "_disable_dynamo", None)
    if probe is None or "torch._dynamo" in sys.modules:
        return
    code = getattr(probe(lambda: None), "__code__", None)
    for value in vars(torch.optim.Optimizer).values():
        fn = getattr(value, "__wrapped__", None)
        if fn is not None and getattr(value, "__code__", None) is code:
            fn.__dynamo_disable = fn


class _own_display:  # noqa: N801 - used like a function, as a context manager
    """The caller's reporter, or (alone, on a terminal) a one-row display of its own."""

    def __init__(self, report, quiet: bool, group: RunGroup, stop: int | None) -> None:
        self.report, self.display = report, None
        if report is None:
            seeds = ",".join(str(c.seed) for c in group.configs)
            total = ((stop or group.protocol.num_updates) - group.start) * len(group.configs)
            self.display = progress.Display([f"{group.algo} seeds {seeds}"], [total], quiet)

    def __enter__(self) -> progress.Reporter:
        if self.display is None:
            return self.report
        self.display.__enter__()
        return self.display.reporter(0)

    def __exit__(self, *exc) -> None:
        if self.display is not None:
            self.display.__exit__(*exc)


def _pretrain(agent, data: Transitions, generators: list, group: RunGroup, report) -> None:
    pretrain = getattr(agent, "pretrain", None)
    if not callable(pretrain):
        return
    report({"state": "pretraining"})
    t = time.perf_counter()
    with autocast(group.protocol.precision, agent.config.device):
        metrics = pretrain(data, generators) or {}
    group.times["pretrain"] = time.perf_counter() - t
    group.log(0, _records(metrics, 1, len(generators)), phase="pretrain")


def _optimise(stack, data: Transitions, generators: list, group: RunGroup, envs, dataset,
              stop: int | None, report) -> None:
    """Updates from the group's start to ``stop`` (the protocol's end by default), with
    logs, evaluations and checkpoints."""
    protocol, agent, n = group.protocol, stack.agent, group.protocol.num_updates
    seeds = [eval_seed(c.seed) for c in group.configs]
    batch_size = group.configs[0].batch_size
    precision, device = protocol.precision, group.configs[0].device
    sums: dict[str, Any] = {}
    tick, tick_u = time.perf_counter(), group.start
    probe = data.obs[:PROBE_ROWS].unsqueeze(0).expand(len(seeds), -1, -1)
    for u in range(group.start + 1, (stop or n) + 1):
        with autocast(precision, device):
            metrics = agent.update(data.sample(batch_size, generators))
        for k, v in metrics.items():
            sums[k] = sums[k] + v if k in sums else v
        is_eval = protocol.evaluates_at(u)
        if not (is_eval or u % protocol.log_every == 0):
            continue
        group.log(u, _records(sums, u - tick_u, len(generators)))
        sums, now = {}, time.perf_counter()
        group.times["train"] += now - tick
        means = None
        if is_eval:
            check_q_values(agent, probe, group, u)
            returns = evaluate_stacked(agent, envs, seeds, who=f"agent {group.algo}")
            means = group.record_eval(u, returns, dataset.normalize_score)
            group.times["eval"] += time.perf_counter() - now
            group.checkpoint(u, stack.seed_states(), generators)
        report({"updates": u - tick_u, "seeds": len(generators), "last_eval": means})
        tick, tick_u = time.perf_counter(), u


def final_evaluation(agent, group: RunGroup, dataset, env_id: str
                     ) -> list[dict[str, Any]] | None:
    """The protocol's final evaluation of every seed, after its last update and apart
    from the curve (None when ``final_eval_episodes`` is 0). Run when the group finishes,
    so a run resumed from its last checkpoint evaluates the same agent on the same starts."""
    protocol = group.protocol
    episodes = protocol.final_eval_episodes
    if not episodes:
        return None
    t = time.perf_counter()
    seeds = [eval_seed(c.seed) + protocol.final_eval_offset() for c in group.configs]
    envs = make_eval_env(env_id, episodes * len(seeds), **env_kwargs_of(dataset))
    try:
        returns = evaluate_stacked(agent, envs, seeds, who=f"agent {group.algo}")
    finally:
        envs.close()
    group.times["eval"] += time.perf_counter() - t
    return [final_eval_record(protocol.num_updates, r, s, dataset.normalize_score)
            for r, s in zip(returns, seeds, strict=True)]


def check_q_values(agent, probe: torch.Tensor, group: RunGroup, update: int) -> None:
    """Stop the run (one line) when the agent's Q-values on a few dataset observations are
    not finite. Once per evaluation, which reads the device anyway: no update waits on
    it. The losses are checked where they are logged (:meth:`RunGroup.log`)."""
    q_values = getattr(agent, "q_values", None)
    if not callable(q_values):
        return
    device = probe.device
    # A q_values that draws random numbers must not shift the run's own.
    cuda = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda), torch.inference_mode():
        q = torch.as_tensor(q_values(probe))
    finite = torch.isfinite(q.reshape(probe.shape[0], -1)).all(-1).tolist()
    if not all(finite):
        seed = group.configs[finite.index(False)].seed
        raise DivergedError(
            f"agent {group.algo} returned non-finite Q-values at update {update} (seed "
            f"{seed}); the run stops before this evaluation: fix the agent, or try a "
            "smaller --set lr=...")


def _records(sums: dict[str, Any], count: int, size: int) -> list[dict[str, float]]:
    """Each seed's metrics averaged over the interval, read from the device in one sync."""
    if not sums:
        return [{} for _ in range(size)]
    table = (torch.stack([torch.as_tensor(v).double().reshape(size) for v in sums.values()])
             / count).tolist()
    return [{k: row[i] for k, row in zip(sums, table, strict=True)} for i in range(size)]
