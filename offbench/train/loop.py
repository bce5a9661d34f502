"""The one train loop every agent shares: sample, update, log, evaluate, checkpoint, resume.

Batches are gathered on the device from tensors loaded once; metrics stay on the device
and are averaged into floats only at log points, so an update never waits on the host.
Batch indices come from a dedicated, checkpointed ``torch.Generator``: a run resumed
from its last checkpoint replays exactly the batches the uninterrupted run would have.

Several seeds train as one stacked model (:mod:`offbench.agents.batched`: seed i keeps
its own init, batch indices and Adam moments, so its run is the one it would have alone)
and/or in worker processes of one thread each; every seed still gets its own run folder.
"""

from __future__ import annotations

import dataclasses
import math
import os
import platform
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from offbench.agents import get_algo
from offbench.agents.base import Transitions
from offbench.agents.batched import is_batchable, split_state, stack_states, stacked_agent
from offbench.envs.evaluate import (
    env_id_of,
    env_kwargs_of,
    eval_seed,
    evaluate,
    evaluate_stacked,
    make_eval_env,
)
from offbench.errors import OffbenchError
from offbench.train import runs

# Below this many seed-updates a worker's start-up (importing torch, ~2-3 s) costs more
# than a second core saves, so small runs stay in one process.
WORKER_MIN_SEED_UPDATES = 20_000


def check_dataset(dataset) -> None:
    """Offline agents here need a Discrete action space and finite arrays."""
    if not isinstance(dataset.action_space, gym.spaces.Discrete):
        raise OffbenchError(
            f"dataset {dataset.id} has action space {dataset.action_space}, not Discrete; "
            "offbench agents are for discrete actions only"
        )
    if len(dataset) == 0:
        raise OffbenchError(f"dataset {dataset.id} holds no transitions")
    for name in ("observations", "rewards", "next_observations"):
        if not np.isfinite(getattr(dataset, name)).all():
            raise OffbenchError(f"dataset {dataset.id} has NaN or infinite {name}; re-collect it")


def _provenance(algo: str, agent_cls: type, config, dataset, env_id: str) -> dict[str, Any]:
    import offbench

    return {
        "algo": algo,
        "algo_class": f"{agent_cls.__module__}:{agent_cls.__qualname__}",
        "config": dataclasses.asdict(config),
        "dataset": {
            "id": dataset.id,
            "sha256": dataset.sha256,
            "env_id": env_id,
            "env_kwargs": env_kwargs_of(dataset),
            "ref_min_score": dataset.ref_min_score,
            "ref_max_score": dataset.ref_max_score,
            "transitions": len(dataset),
            "episodes": dataset.num_episodes,
        },
        "protocol": {
            "eval_every": config.eval_every,
            "eval_episodes": config.eval_episodes,
            "eval_seed": eval_seed(config.seed),
            "policy": "greedy (agent.act)",
            "vectorization": "gymnasium sync vector env, first episode of each sub-env "
                             "(stacked seeds share one vector env, each its own sub-envs)",
            "score": "final = last evaluation; "
                     "normalized = 100 (R - ref_min) / (ref_max - ref_min)",
        },
        "offbench_version": offbench.__version__,
        "git_commit": runs.git_commit(),
        "versions": {"python": platform.python_version(), "torch": torch.__version__,
                     "gymnasium": gym.__version__, "numpy": np.__version__},
    }


def _check_resumable(ckpt: dict, algo: str, config, path: Path) -> None:
    if ckpt.get("algo") != algo:
        raise OffbenchError(
            f"checkpoint {path} was written by algorithm '{ckpt.get('algo')}', not '{algo}'; "
            f"resume with --algo {ckpt.get('algo')} or pick another --out"
        )
    now = dataclasses.asdict(config)
    changed = sorted(k for k, v in ckpt.get("config", {}).items()
                     if k != "num_updates" and now.get(k) != v)
    if changed:
        raise OffbenchError(
            f"cannot resume {path.parent}: options {', '.join(changed)} differ from the "
            "checkpoint's; resume with the same options or pick another --out"
        )


def _progress(quiet: bool) -> Progress:
    console = Console(stderr=True)
    return Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[ups]} upd/s"), TextColumn("eval {task.fields[last_eval]}"),
        TimeElapsedColumn(), console=console, disable=quiet or not console.is_terminal,
    )


def train(
    algo: str,
    dataset,
    config,
    run_dir: str | Path,
    *,
    resume: bool = False,
    overwrite: bool = False,
    quiet: bool = False,
) -> dict[str, Any]:
    """Train ``algo`` offline on ``dataset`` with ``config``; returns the run's summary.

    Writes the run files (see :mod:`offbench.train.runs`) into ``run_dir``. With
    ``resume`` it continues from the last checkpoint there (a complete run is returned
    as it is); without it an existing run is refused unless ``overwrite``.
    """
    return train_stacked(algo, dataset, [config], [run_dir], resume=resume,
                         overwrite=overwrite, quiet=quiet)[0]


def _slot_files(run_dir: Path) -> dict[str, Path]:
    return {name: run_dir / name for name in
            (runs.CONFIG, runs.METRICS, runs.EVALS, runs.CHECKPOINT, runs.SUMMARY)}


def train_stacked(
    algo: str,
    dataset,
    configs: list,
    run_dirs: list[str | Path],
    *,
    resume: bool = False,
    overwrite: bool = False,
    quiet: bool = False,
) -> list[dict[str, Any]]:
    """:func:`train` for several seeds at once as one stacked model; one run folder each.

    ``configs`` differ only in ``seed`` and, when resuming, every run must stand at the
    same checkpoint (``run_seeds`` groups them so). One config trains a plain agent.
    """
    agent_cls = get_algo(algo) if isinstance(algo, str) else algo
    stacked = len(configs) > 1
    if stacked and not is_batchable(agent_cls):
        raise OffbenchError(f"{agent_cls.__name__} cannot train stacked seeds; use --workers")
    check_dataset(dataset)
    env_id = env_id_of(dataset)
    run_dirs = [Path(d) for d in run_dirs]
    files = [_slot_files(d) for d in run_dirs]
    for run_dir, f in zip(run_dirs, files, strict=True):
        if run_dir.exists() and any(run_dir.iterdir()) and not (resume or overwrite):
            raise OffbenchError(
                f"{run_dir} already holds a run; pass --resume to continue it, --overwrite to "
                "replace it, or another --out"
            )
        runs.ensure_writable(run_dir)
        if overwrite and not resume:
            for path in f.values():
                path.unlink(missing_ok=True)

    # An external config needs only seed, batch_size, num_updates, eval_every, eval_episodes.
    config = configs[0]
    device = getattr(config, "device", "cpu")
    log_every = getattr(config, "log_every", 100)
    torch.set_num_threads(max(1, int(getattr(config, "threads", 1))))
    # Adam's second moments turn denormal after a few hundred updates and slow its
    # kernels ~10x on CPU; flushing them to zero changes no result that matters.
    torch.set_flush_denormal(True)
    torch.manual_seed(config.seed)
    data = Transitions.from_dataset(dataset, device)
    obs_dim, num_actions = data.obs.shape[1], dataset.num_actions
    if stacked:
        agent, template = stacked_agent(agent_cls, configs, obs_dim, num_actions)
    else:
        agent, template = agent_cls(config, obs_dim, num_actions), None
    generators = [torch.Generator(device=device).manual_seed(c.seed) for c in configs]

    start, train_time, eval_time, pretrain_time = 0, 0.0, 0.0, 0.0
    bests: list[Any] = [None] * len(configs)
    ckpts = [runs.load_checkpoint(f[runs.CHECKPOINT])
             if resume and f[runs.CHECKPOINT].exists() else None for f in files]
    if any(c is not None for c in ckpts):
        if any(c is None for c in ckpts) or len({c["update"] for c in ckpts}) > 1:
            raise OffbenchError("stacked seeds must resume from the same update; "
                                "run them with --batch-seeds off")
        for c, cfg, f in zip(ckpts, configs, files, strict=True):
            _check_resumable(c, algo, cfg, f[runs.CHECKPOINT])
        ckpt = ckpts[0]
        if ckpt["update"] > config.num_updates:
            raise OffbenchError(
                f"{run_dirs[0]} is already at update {ckpt['update']}, beyond --steps "
                f"{config.num_updates}; resume with --steps {ckpt['update']} or more"
            )
        if (all(f[runs.SUMMARY].exists() for f in files)
                and ckpt["update"] == config.num_updates):
            return [runs.read_json(f[runs.SUMMARY]) for f in files]
        if stacked:
            agent.load_state_dict(stack_states([c["agent"] for c in ckpts], agent.state_dict()))
        else:
            agent.load_state_dict(ckpt["agent"])
        for g, c in zip(generators, ckpts, strict=True):
            g.set_state(c["generator"])
        torch.set_rng_state(ckpt["torch_rng"])
        start, train_time, eval_time = ckpt["update"], ckpt["train_time_s"], ckpt["eval_time_s"]
        pretrain_time = ckpt.get("pretrain_time_s", 0.0)
        bests = [c.get("best") for c in ckpts]
        for f in files:
            for name in (runs.METRICS, runs.EVALS):
                runs.keep_upto(f[name], start)
            f[runs.SUMMARY].unlink(missing_ok=True)
    else:
        for cfg, f in zip(configs, files, strict=True):
            for name in (runs.METRICS, runs.EVALS, runs.SUMMARY, runs.CHECKPOINT):
                f[name].unlink(missing_ok=True)
            runs.write_json(f[runs.CONFIG], _provenance(algo, agent_cls, cfg, dataset, env_id))
        pretrain = getattr(agent, "pretrain", None)
        if callable(pretrain):
            t = time.perf_counter()
            pre = pretrain(data, generators if stacked else generators[0]) or {}
            pretrain_time = time.perf_counter() - t
            for k, f in enumerate(files):
                runs.append_jsonl(f[runs.METRICS], {"update": 0, "phase": "pretrain", **{
                    name: _seed_value(v, k, stacked) for name, v in pre.items()}})

    envs = make_eval_env(env_id, config.eval_episodes * len(configs), **env_kwargs_of(dataset))
    sample_from = generators if stacked else generators[0]
    n, last_eval = config.num_updates, "-"
    sums: dict[str, Any] = {}
    count, started = 0, time.perf_counter()
    seeds = [c.seed for c in configs]
    label = f"{algo} seed{'s' if stacked else ''} {','.join(map(str, seeds))}"
    try:
        with _progress(quiet) as bar:
            task = bar.add_task(label, total=n, completed=start, ups="-", last_eval=last_eval)
            tick, tick_u = time.perf_counter(), start
            for u in range(start + 1, n + 1):
                metrics = agent.update(data.sample(config.batch_size, sample_from))
                for k, v in metrics.items():
                    sums[k] = sums[k] + v if k in sums else v
                count += 1
                is_eval = u % config.eval_every == 0 or u == n
                if not (is_eval or u % log_every == 0):
                    continue
                records = _records(u, sums, count, len(configs), stacked)
                for record, f in zip(records, files, strict=True):
                    bad = [k for k, v in record.items() if not math.isfinite(v)]
                    if bad:
                        raise OffbenchError(
                            f"{algo} diverged at update {u} ({bad[0]} is not finite); try a "
                            "smaller --set lr=... or --set huber=true"
                        )
                    runs.append_jsonl(f[runs.METRICS], record)
                sums, count = {}, 0
                now = time.perf_counter()
                ups = (u - tick_u) / max(now - tick, 1e-9)
                train_time += now - tick
                if is_eval:
                    if stacked:
                        all_returns = evaluate_stacked(agent, envs, [eval_seed(s) for s in seeds])
                    else:
                        all_returns = [evaluate(agent, envs, eval_seed(config.seed))]
                    states = (split_state(agent.state_dict(), template, len(configs)) if stacked
                              else [agent.state_dict()])
                    means = []
                    for k, (returns, f) in enumerate(zip(all_returns, files, strict=True)):
                        mean = float(np.mean(returns))
                        norm = dataset.normalize_score(mean)
                        norm = None if norm is None else float(norm)
                        runs.append_jsonl(f[runs.EVALS], {
                            "update": u, "returns": returns, "mean_return": mean,
                            "normalized": norm,
                        })
                        if bests[k] is None or mean > bests[k]["mean_return"]:
                            bests[k] = {"update": u, "mean_return": mean, "normalized": norm}
                        means.append(mean)
                    last_eval = "/".join(f"{m:.1f}" for m in means)
                    eval_time += time.perf_counter() - now
                    for k, (cfg, f) in enumerate(zip(configs, files, strict=True)):
                        runs.save_checkpoint(f[runs.CHECKPOINT], {
                            "algo": algo, "config": dataclasses.asdict(cfg), "update": u,
                            "agent": states[k], "generator": generators[k].get_state(),
                            "torch_rng": torch.get_rng_state(), "train_time_s": train_time,
                            "eval_time_s": eval_time, "pretrain_time_s": pretrain_time,
                            "best": bests[k], "stacked_seeds": len(configs),
                        })
                bar.update(task, completed=u, ups=f"{ups:.0f}", last_eval=last_eval)
                tick, tick_u = time.perf_counter(), u
    finally:
        envs.close()

    summaries = []
    for cfg, f, best in zip(configs, files, bests, strict=True):
        final = runs.read_jsonl(f[runs.EVALS])[-1]
        ups = n / train_time if train_time > 0 else None
        summary = {
            "status": "complete",
            "algo": algo,
            "dataset_id": dataset.id,
            "dataset_sha256": dataset.sha256,
            "seed": cfg.seed,
            "num_updates": n,
            "final_update": final["update"],
            "final_return": final["mean_return"],
            "final_normalized": final["normalized"],
            "best_return": best["mean_return"],
            "best_normalized": best["normalized"],
            "best_update": best["update"],
            "score_note": None if final["normalized"] is not None
            else "no reference scores: raw returns",
            "updates_per_s": ups,
            "stacked_seeds": len(configs),
            "seed_updates_per_s": None if ups is None else ups * len(configs),
            "train_time_s": train_time,
            "eval_time_s": eval_time,
            "pretrain_time_s": pretrain_time,
            "wall_time_s": train_time + eval_time + pretrain_time,
            "session_wall_time_s": time.perf_counter() - started,
            "resumed_from": start or None,
        }
        runs.write_json(f[runs.SUMMARY], summary)
        summaries.append(summary)
    return summaries


def _seed_value(v, k: int, stacked: bool) -> float:
    return float(v[k]) if stacked else float(v)


def _records(u: int, sums: dict[str, Any], count: int, num_seeds: int,
             stacked: bool) -> list[dict[str, float]]:
    """Each seed's metrics averaged over the interval, read from the device in one sync."""
    if not stacked:
        return [{"update": u, **{k: float(v) / count for k, v in sums.items()}}]
    table = (torch.stack([v.double() for v in sums.values()]) / count).tolist()
    return [{"update": u, **{k: row[i] for k, row in zip(sums, table, strict=True)}}
            for i in range(num_seeds)]


def available_cores() -> int:
    """CPU cores this process may run on (the affinity mask, not the machine's total)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def plan_workers(num_seeds: int, num_updates: int, batchable: bool,
                 workers: int | None = None, batch_seeds: bool | None = None
                 ) -> tuple[int, bool]:
    """(worker processes, stack seeds within each) for ``offbench eval --seeds``.

    Default: one single-thread worker per core when the budget amortizes a worker's
    start-up, and the seeds of each worker stacked into one model when the agent can.
    """
    if batch_seeds is None:
        batch_seeds = batchable
    if batch_seeds and not batchable:
        raise OffbenchError("--batch-seeds on: this agent cannot stack seeds (it sets no "
                            "batchable = True); use --workers instead")
    if workers is None:
        big = num_seeds * num_updates >= WORKER_MIN_SEED_UPDATES
        workers = min(available_cores(), num_seeds) if big else 1
    if workers < 1:
        raise OffbenchError(f"--workers must be a positive integer, got {workers}")
    return max(1, min(workers, num_seeds)), batch_seeds


def _train_seeds(algo: str, dataset, config, seeds: list[int], out, *, batch_seeds: bool,
                 resume: bool, overwrite: bool, quiet: bool) -> list[dict[str, Any]]:
    """Seeds in this process: stacked groups of seeds at the same checkpoint, or one by one."""
    paths = {s: runs.run_path(out, dataset.id, algo, s) for s in seeds}
    groups: dict[Any, list[int]] = {}
    for seed in seeds:
        key = seed
        if batch_seeds:
            ckpt_path = paths[seed] / runs.CHECKPOINT
            key = "fresh"
            if resume and ckpt_path.exists():
                # Complete runs and each checkpointed update form their own group.
                ckpt = runs.load_checkpoint(ckpt_path)
                done = (paths[seed] / runs.SUMMARY).exists()
                key = ("at", ckpt.get("update"), done)
        groups.setdefault(key, []).append(seed)
    summaries = {}
    for group in groups.values():
        configs = [dataclasses.replace(config, seed=s) for s in group]
        results = train_stacked(algo, dataset, configs, [paths[s] for s in group],
                                resume=resume, overwrite=overwrite, quiet=quiet)
        for s, summary in zip(group, results, strict=True):
            summaries[s] = {**summary, "run_dir": str(paths[s])}
    return [summaries[s] for s in seeds]


def _worker(algo: str, dataset_id: str, config, seeds: list[int], out, kwargs: dict
            ) -> list[dict[str, Any]]:
    from offbench.data import load_dataset

    return _train_seeds(algo, load_dataset(dataset_id), config, seeds, out, **kwargs)


def run_seeds(
    algo: str,
    dataset_id: str,
    seeds: list[int],
    out: str | Path = "runs",
    overrides: dict[str, Any] | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    quiet: bool = False,
    workers: int | None = None,
    batch_seeds: bool | None = None,
) -> list[dict[str, Any]]:
    """``offbench eval``: one run per seed of ``algo`` on ``dataset_id`` under ``out``.

    Seeds are spread over ``workers`` processes and stacked into one model per worker
    (``batch_seeds``); both default from the core count, budget and agent
    (:func:`plan_workers`). Everything a user can get wrong (algo, options, out, dataset)
    is checked before the first update. Returns each seed's summary with ``run_dir``.
    """
    from offbench.agents import make_config
    from offbench.data import catalog_entries, load_dataset

    agent_cls = get_algo(algo)
    config = make_config(agent_cls, overrides)
    runs.ensure_writable(out)
    dataset = load_dataset(dataset_id, download=dataset_id in catalog_entries())
    check_dataset(dataset)
    n_workers, batch = plan_workers(len(seeds), config.num_updates, is_batchable(agent_cls),
                                    workers, batch_seeds)
    kwargs = {"batch_seeds": batch, "resume": resume, "overwrite": overwrite, "quiet": quiet}
    if n_workers == 1:
        return _train_seeds(algo, dataset, config, seeds, out, **kwargs)

    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    chunks = [seeds[i::n_workers] for i in range(n_workers)]
    kwargs["quiet"] = True  # several bars from several processes would interleave
    # spawn, not fork: a forked child inherits torch's thread pools in an unknown state.
    with ProcessPoolExecutor(n_workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        futures = [ex.submit(_worker, algo, dataset.id, config, chunk, out, kwargs)
                   for chunk in chunks]
        by_seed = {s["seed"]: s for fut in futures for s in fut.result()}
    return [by_seed[s] for s in seeds]
