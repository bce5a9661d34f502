"""Regenerate the whole standard catalog and the bundled mirror in ``datasets/``.

Every standard dataset is made by one recorded ``offbench collect`` command (``COMMANDS``); this
script runs each of them (in-process, through the same ``offbench.collect.collect`` the CLI
calls) into a private OFFBENCH_HOME, publishes the results as a mirror, and writes
``datasets/catalog.json`` with sizes, sha256s, reference scores, data statistics and the wall
time of each collection.

    python scripts/build_catalog.py                    # everything (about 20 min on one core)
    python scripts/build_catalog.py --home scratch/catalog-home   # keep/reuse the store
    python scripts/build_catalog.py --home H --only cartpole,acrobot/medium   # re-collect some

Collections are seeded: on the same machine and package versions a rerun gives the same bytes.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

GYM = [("CartPole-v1", "cartpole"), ("MountainCar-v0", "mountaincar"), ("Acrobot-v1", "acrobot")]
DQLRND_STEPS = 100_000
LEVEL_STEPS = 50_000

# Acrobot learns within a few thousand steps: evaluate often enough to catch its medium level.
LEVEL_OPTS = {"Acrobot-v1": " --opt eval_every=1000"}

COMMANDS: list[str] = []
for _env, _ns in GYM:
    _opts = LEVEL_OPTS.get(_env, "")
    COMMANDS += [
        f"offbench collect --env {_env} --policy dqlrnd --steps {DQLRND_STEPS} --seed 0 "
        f"--id offbench/{_ns}/dqlrnd-v0",
        f"offbench collect --env {_env} --policy random --steps {LEVEL_STEPS} --seed 0 "
        f"--id offbench/{_ns}/random-v0",
        # expert before medium: they share one cached training run, timed with the expert
        f"offbench collect --env {_env} --policy expert --steps {LEVEL_STEPS} --seed 0 "
        f"--id offbench/{_ns}/expert-v0{_opts}",
        f"offbench collect --env {_env} --policy medium --steps {LEVEL_STEPS} --seed 0 "
        f"--id offbench/{_ns}/medium-v0{_opts}",
    ]
COMMANDS.append(
    "offbench collect --env offbench/GridWorld-4x8-v0 --policy gridworld-uniform --steps 10000 "
    "--seed 0 --id offbench/gridworld/random-v0 --opt coverage=0.65"
)

def parse_command(command: str) -> dict:
    """The arguments of a recorded ``offbench collect`` command line."""
    argv = shlex.split(command)
    if argv[:2] != ["offbench", "collect"]:
        raise ValueError(f"not an offbench collect command: {command}")
    args = {"options": {}}
    it = iter(argv[2:])
    for flag in it:
        value = next(it)
        if flag == "--opt":
            key, _, val = value.partition("=")
            args["options"][key] = val
        else:
            args[flag.lstrip("-")] = value
    return {"env_id": args["env"], "policy": args["policy"], "steps": int(args["steps"]),
            "seed": int(args["seed"]), "dataset_id": args["id"], "options": args["options"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--home", help="OFFBENCH_HOME to collect into (default: a temp dir)")
    ap.add_argument("--out", default=str(REPO / "datasets"), help="mirror folder to write")
    ap.add_argument("--only", default="",
                    help="re-collect the ids containing any of these comma-separated texts")
    args = ap.parse_args()
    home = Path(args.home or tempfile.mkdtemp(prefix="offbench-catalog-")).resolve()
    os.environ["OFFBENCH_HOME"] = str(home)

    import torch
    from gymnasium.envs.registration import parse_env_id

    torch.set_num_threads(1)
    import offbench
    from offbench.collect import collect
    from offbench.collect.refscores import normalized, reference_scores
    from offbench.data import mirror, store
    from offbench.fs import atomic_write, make_dirs, staging_dir
    out = Path(args.out).resolve()
    timings_path = home / "collect_seconds.json"
    timings = json.loads(timings_path.read_text()) if timings_path.exists() else {}

    for command in COMMANDS:
        job = parse_command(command)
        did = job["dataset_id"]
        if any(t and t in did for t in args.only.split(",")) and store.is_installed(did):
            store.delete(did)
        if store.is_installed(did):
            print(f"reuse   {did}", flush=True)
            continue
        print(f"collect {did} ...", flush=True)
        t0 = time.perf_counter()
        collect(job["env_id"], job["policy"], job["steps"], job["seed"], did,
                options=job["options"], metadata=reference_scores(job["env_id"]))
        timings[did] = round(time.perf_counter() - t0, 1)
        atomic_write(timings_path, json.dumps(timings, indent=2))
        print(f"        {did}: {timings[did]} s", flush=True)

    ids = [parse_command(c)["dataset_id"] for c in COMMANDS]
    # in scratch/, on the same filesystem as out, so the moves below are renames
    with staging_dir(REPO / "scratch", "catalog") as staging:
        mirror.publish(ids, staging)
        index = json.loads((staging / mirror.INDEX).read_text())
        catalog = {"format": "offbench-catalog/1", "offbench_version": offbench.__version__,
                   "datasets": {}}
        for command, did in zip(COMMANDS, ids, strict=True):
            ds = store.load_installed(did)
            meta = index["datasets"][did]["metadata"]
            rets = ds.episode_returns
            refs = {k: meta[k] for k in ("ref_min_score", "ref_min_source", "ref_max_score",
                                         "ref_max_source")}
            catalog["datasets"][did] = {
                "id": did,
                "env_id": meta["env_id"],
                "env_version": parse_env_id(meta["env_id"])[2],
                "total_steps": len(ds),
                "total_episodes": ds.num_episodes,
                # the store's files (what `datasets verify` re-hashes), and the manifest apart
                "files": {store.DATA_FILE: index["datasets"][did]["files"][store.DATA_FILE]},
                "manifest": index["datasets"][did]["files"][store.MANIFEST],
                **refs,
                "mean_return": round(float(rets.mean()), 3),
                "normalized_mean_return": round(normalized(float(rets.mean()), refs), 2),
                "command": command,
                "collect_seconds": timings.get(did),
                "offbench_version": meta.get("versions", {}).get("offbench"),
                "metadata": meta,
            }
            if job_policy(command) == "gridworld-uniform":
                catalog["datasets"][did]["note"] = (
                    "episodes are one-step samples, not trajectories: their mean return is "
                    "not a policy score"
                )
            score = catalog["datasets"][did]["normalized_mean_return"]
            if did.endswith("/expert-v0") and score < 95:
                catalog["datasets"][did]["note"] = (
                    f"this expert's data scores {score:.1f} normalized: it falls short of the "
                    "documented reference (ref_max_score), and normalized scores stay "
                    "relative to that reference"
                )
            print(f"{did:36s} {ds.num_episodes:6d} ep  mean {rets.mean():9.2f}  "
                  f"size {index['datasets'][did]['files']['data.h5']['size']:>9,}", flush=True)
        atomic_write(staging / "catalog.json", json.dumps(catalog, indent=2, sort_keys=True) + "\n")
        atomic_write(staging / "README.md", readme(catalog["datasets"]))
        make_dirs(out)
        for item in sorted(staging.iterdir()):
            dest = out / item.name
            if dest.is_dir():
                shutil.rmtree(dest)
            os.replace(item, dest)
    total = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"wrote {out} ({total / 1e6:.1f} MB); store kept at {home}", file=sys.stderr)


def job_policy(command: str) -> str:
    return parse_command(command)["policy"]


def readme(entries: dict) -> str:
    """datasets/README.md: the catalog as a table (generated, like everything here)."""
    lines = [
        "# Standard datasets (bundled mirror)",
        "",
        "Generated by `python scripts/build_catalog.py`; do not edit. This folder is a mirror",
        "root (`index.json` plus `<namespace>/<name>-vN/{data.h5,manifest.json}`) and holds the",
        "standard catalog (`catalog.json`). `offbench download ID` installs from here by default.",
        "",
        "| id | env | steps | episodes | size (bytes) | mean return | normalized | ref min | "
        "ref max | collect (s) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for did, e in entries.items():
        lines.append(
            f"| {did} | {e['env_id']} | {e['total_steps']} | {e['total_episodes']} | "
            f"{e['files']['data.h5']['size']} | {e['mean_return']:.2f} | "
            f"{e['normalized_mean_return']:.1f} | {e['ref_min_score']:.2f} | "
            f"{e['ref_max_score']:.2f} | {e['collect_seconds']} |"
        )
    lines += ["", "Reference sources:", ""]
    seen = set()
    for e in entries.values():
        for k in ("ref_min_source", "ref_max_source"):
            if (e["env_id"], k) not in seen:
                seen.add((e["env_id"], k))
                lines.append(f"- {e['env_id']} {k[4:7]}: {e[k]}")
    lines += ["", "Commands (each entry's `command` in catalog.json):", "", "```"]
    lines += [e["command"] for e in entries.values()] + ["```", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
