"""Load time and disk size: offbench's flat HDF5 against Minari's per-episode layout.

Collects 100k random CartPole steps into a temporary OFFBENCH_HOME, exports them
to Minari, then times (median of 3) ``offbench.load_dataset`` against
``minari.load_dataset`` + iterating every episode into flat arrays.

    python bench/load.py [--steps 100000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def dir_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="offbench-bench-"))
    os.environ["OFFBENCH_HOME"] = str(tmp / "home")
    os.environ["MINARI_DATASETS_PATH"] = str(tmp / "minari")

    import minari
    import numpy as np

    import offbench
    from offbench.collect import collect
    from offbench.data import store
    from offbench.data.minari_io import export_to_minari

    did = collect("CartPole-v1", "random", args.steps, 0, "bench/cartpole/random-v0")
    ds = offbench.load_dataset(did)
    export_to_minari(ds)

    def load_offbench():
        return offbench.load_dataset(did)

    def load_minari():
        m = minari.load_dataset(did)
        obs, act, rew = [], [], []
        for ep in m.iterate_episodes():
            obs.append(ep.observations[:-1])
            act.append(ep.actions)
            rew.append(ep.rewards)
        return np.concatenate(obs), np.concatenate(act), np.concatenate(rew)

    times = {"offbench": [], "minari": []}
    for _ in range(args.rounds):  # interleaved, so drift on a shared machine hits both
        for name, fn in (("offbench", load_offbench), ("minari", load_minari)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    sizes = {
        "offbench": dir_size(store.dataset_dir(did)),
        "minari": dir_size(Path(os.environ["MINARI_DATASETS_PATH"]) / did),
    }
    print(
        f"{args.steps} random CartPole-v1 steps, {ds.num_episodes} episodes, median of {args.rounds}"
    )
    for name in ("offbench", "minari"):
        print(
            f"  {name:9s} load {statistics.median(times[name]):8.3f} s   disk {sizes[name] / 1e6:8.2f} MB"
        )
    t_o, t_m = statistics.median(times["offbench"]), statistics.median(times["minari"])
    print(
        f"  ratio     load {t_m / t_o:8.1f}x faster  disk {sizes['minari'] / sizes['offbench']:8.1f}x smaller"
    )


if __name__ == "__main__":
    main()
