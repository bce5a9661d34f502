"""The one train loop every agent shares: sample, update, log, evaluate, checkpoint, resume.

Batches are gathered on the device from tensors loaded once; metrics stay on the device
and are averaged into floats only at log points, so an update never waits on the host.
Batch indices come from a dedicated, checkpointed ``torch.Generator``: a run resumed
from its last checkpoint replays exactly the batches the uninterrupted run would have.
"""

from __future__ import annotations

import dataclasses
import math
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
from offbench.errors import OffbenchError
from offbench.train import runs
from offbench.train.evaluate import (
    env_id_of,
    env_kwargs_of,
    eval_seed,
    evaluate,
    make_eval_env,
)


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
            "vectorization": "gymnasium sync vector env, first episode of each sub-env",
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
    agent_cls = get_algo(algo) if isinstance(algo, str) else algo
    check_dataset(dataset)
    env_id = env_id_of(dataset)
    run_dir = Path(run_dir)
    files = {name: run_dir / name for name in
             (runs.CONFIG, runs.METRICS, runs.EVALS, runs.CHECKPOINT, runs.SUMMARY)}
    if run_dir.exists() and any(run_dir.iterdir()) and not (resume or overwrite):
        raise OffbenchError(
            f"{run_dir} already holds a run; pass --resume to continue it, --overwrite to "
            "replace it, or another --out"
        )
    runs.ensure_writable(run_dir)
    if overwrite and not resume:
        for f in files.values():
            f.unlink(missing_ok=True)

    # An external config needs only seed, batch_size, num_updates, eval_every, eval_episodes.
    device = getattr(config, "device", "cpu")
    log_every = getattr(config, "log_every", 100)
    torch.set_num_threads(max(1, int(getattr(config, "threads", 1))))
    torch.manual_seed(config.seed)
    data = Transitions.from_dataset(dataset, device)
    agent = agent_cls(config, data.obs.shape[1], dataset.num_actions)
    generator = torch.Generator(device=device).manual_seed(config.seed)

    start, train_time, eval_time, pretrain_time, best = 0, 0.0, 0.0, 0.0, None
    ckpt = None
    if resume and files[runs.CHECKPOINT].exists():
        ckpt = runs.load_checkpoint(files[runs.CHECKPOINT])
    if ckpt is not None:
        _check_resumable(ckpt, algo, config, files[runs.CHECKPOINT])
        if ckpt["update"] > config.num_updates:
            raise OffbenchError(
                f"{run_dir} is already at update {ckpt['update']}, beyond --steps "
                f"{config.num_updates}; resume with --steps {ckpt['update']} or more"
            )
        if files[runs.SUMMARY].exists() and ckpt["update"] == config.num_updates:
            return runs.read_json(files[runs.SUMMARY])
        agent.load_state_dict(ckpt["agent"])
        generator.set_state(ckpt["generator"])
        torch.set_rng_state(ckpt["torch_rng"])
        start, train_time, eval_time = ckpt["update"], ckpt["train_time_s"], ckpt["eval_time_s"]
        pretrain_time = ckpt.get("pretrain_time_s", 0.0)
        best = ckpt.get("best")
        for name in (runs.METRICS, runs.EVALS):
            runs.keep_upto(files[name], start)
        files[runs.SUMMARY].unlink(missing_ok=True)
    else:
        for name in (runs.METRICS, runs.EVALS, runs.SUMMARY, runs.CHECKPOINT):
            files[name].unlink(missing_ok=True)
        runs.write_json(files[runs.CONFIG], _provenance(algo, agent_cls, config, dataset, env_id))
        pretrain = getattr(agent, "pretrain", None)
        if callable(pretrain):
            t = time.perf_counter()
            pre = pretrain(data, generator) or {}
            pretrain_time = time.perf_counter() - t
            runs.append_jsonl(files[runs.METRICS], {"update": 0, "phase": "pretrain",
                                                    **{k: float(v) for k, v in pre.items()}})

    envs = make_eval_env(env_id, config.eval_episodes, **env_kwargs_of(dataset))
    n, last_eval = config.num_updates, "-"
    sums: dict[str, Any] = {}
    count, started = 0, time.perf_counter()
    try:
        with _progress(quiet) as bar:
            task = bar.add_task(f"{algo} seed {config.seed}", total=n, completed=start,
                                ups="-", last_eval=last_eval)
            tick, tick_u = time.perf_counter(), start
            for u in range(start + 1, n + 1):
                metrics = agent.update(data.sample(config.batch_size, generator))
                for k, v in metrics.items():
                    sums[k] = sums[k] + v if k in sums else v
                count += 1
                is_eval = u % config.eval_every == 0 or u == n
                if not (is_eval or u % log_every == 0):
                    continue
                record = {"update": u, **{k: float(v) / count for k, v in sums.items()}}
                bad = [k for k, v in record.items() if not math.isfinite(v)]
                if bad:
                    raise OffbenchError(
                        f"{algo} diverged at update {u} ({bad[0]} is not finite); try a smaller "
                        "--set lr=... or --set huber=true"
                    )
                runs.append_jsonl(files[runs.METRICS], record)
                sums, count = {}, 0
                now = time.perf_counter()
                ups = (u - tick_u) / max(now - tick, 1e-9)
                train_time += now - tick
                if is_eval:
                    returns = evaluate(agent, envs, eval_seed(config.seed))
                    mean = float(np.mean(returns))
                    norm = dataset.normalize_score(mean)
                    norm = None if norm is None else float(norm)
                    runs.append_jsonl(files[runs.EVALS], {
                        "update": u, "returns": returns, "mean_return": mean, "normalized": norm,
                    })
                    if best is None or mean > best["mean_return"]:
                        best = {"update": u, "mean_return": mean, "normalized": norm}
                    last_eval = f"{mean:.1f}"
                    eval_time += time.perf_counter() - now
                    runs.save_checkpoint(files[runs.CHECKPOINT], {
                        "algo": algo, "config": dataclasses.asdict(config), "update": u,
                        "agent": agent.state_dict(), "generator": generator.get_state(),
                        "torch_rng": torch.get_rng_state(), "train_time_s": train_time,
                        "eval_time_s": eval_time, "pretrain_time_s": pretrain_time, "best": best,
                    })
                bar.update(task, completed=u, ups=f"{ups:.0f}", last_eval=last_eval)
                tick, tick_u = time.perf_counter(), u
    finally:
        envs.close()

    final = runs.read_jsonl(files[runs.EVALS])[-1]
    summary = {
        "status": "complete",
        "algo": algo,
        "dataset_id": dataset.id,
        "dataset_sha256": dataset.sha256,
        "seed": config.seed,
        "num_updates": n,
        "final_update": final["update"],
        "final_return": final["mean_return"],
        "final_normalized": final["normalized"],
        "best_return": best["mean_return"],
        "best_normalized": best["normalized"],
        "best_update": best["update"],
        "score_note": None if final["normalized"] is not None
        else "no reference scores: raw returns",
        "updates_per_s": n / train_time if train_time > 0 else None,
        "train_time_s": train_time,
        "eval_time_s": eval_time,
        "pretrain_time_s": pretrain_time,
        "wall_time_s": train_time + eval_time + pretrain_time,
        "session_wall_time_s": time.perf_counter() - started,
        "resumed_from": start or None,
    }
    runs.write_json(files[runs.SUMMARY], summary)
    return summary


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
) -> list[dict[str, Any]]:
    """``offbench eval``: one run per seed of ``algo`` on ``dataset_id`` under ``out``.

    Everything a user can get wrong (algo, options, out, dataset) is checked before
    the first update. Returns each seed's summary with its ``run_dir`` added.
    """
    from offbench.agents import make_config
    from offbench.data import catalog_entries, load_dataset

    agent_cls = get_algo(algo)
    config = make_config(agent_cls, overrides)
    runs.ensure_writable(out)
    dataset = load_dataset(dataset_id, download=dataset_id in catalog_entries())
    check_dataset(dataset)
    summaries = []
    for seed in seeds:
        seeded = dataclasses.replace(config, seed=seed)
        path = runs.run_path(out, dataset.id, algo, seed)
        summary = train(algo, dataset, seeded, path, resume=resume, overwrite=overwrite,
                        quiet=quiet)
        summaries.append({**summary, "run_dir": str(path)})
    return summaries
