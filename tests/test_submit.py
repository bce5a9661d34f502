"""`offbench submit`: a new method's row beside the committed baselines, trained into the
user's folder; and `offbench sweep` refusing, before any cell, what the committed
protocol does not define.

The end-to-end test installs a Double DQN plug-in (with an option of its own) with pip
into a temporary venv, as a user would, and submits it on two datasets x two seeds.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from tests._cli import one_line_error, run

REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "leaderboards"
PROTOCOL = COMMITTED / "protocol.toml"
CART, GRIDW = "offbench/cartpole/random-v0", "offbench/gridworld/full-v1"
# A new method no plug-in has to provide: the built-in DQL under its class path.
NEW = "offbench.agents.dql:DQL"


def tree_hash(root: Path) -> str:
    """Every file's path and bytes under ``root``."""
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize("args, pattern", [
    (("--algo", "dql"), "dql is already on the leaderboard of"),
    (("--algo", NEW, "--datasets", "offbench/cartpole/nope-v0"),
     "--datasets: offbench/cartpole/nope-v0 is not among the datasets of"),
    (("--algo", NEW, "--seeds", "7"), "--seeds: 7 is not among the seeds of"),
    (("--algo", NEW, "--set", "num_updates=5"), "--set num_updates: the protocol file fixes"),
    (("--algo", NEW, "--set", "lrr=1"), "--set lrr: not an option of"),
    (("--algo", NEW, "--steps", "0"), "--steps must be a positive integer"),
    (("--algo", NEW, "--out", str(COMMITTED / "mine")), "is inside the committed leaderboard"),
])
def test_submit_mistakes_are_one_line_before_anything_is_written(tmp_path, args, pattern):
    before = tree_hash(COMMITTED)
    one_line_error(run("submit", "--protocol", str(PROTOCOL), *args), pattern)
    assert tree_hash(COMMITTED) == before and not (COMMITTED / "mine").exists()


@pytest.mark.parametrize("args, what", [
    (("--datasets", CART, "--steps", "1000"), "--steps 1000"),
    (("--datasets", CART, "--seeds", "0-6"), "--seeds 5-6"),
    (("--datasets", CART, "--algos", NEW), f"--algos {NEW}"),
    (("--datasets", CART, "--set", "lr=1e-3"), "--set lr=1e-3"),
])
def test_a_sweep_of_the_committed_protocol_refuses_other_runs_before_training(args, what):
    before = tree_hash(COMMITTED)
    res = run("sweep", "--protocol", str(PROTOCOL), "--quiet", *args)
    one_line_error(res, f"is the committed protocol: a sweep with {what} would train")
    assert "offbench submit --algo" in " ".join(res.output.split())
    assert "allow-mixed" not in res.output  # no flag that does not exist
    assert tree_hash(COMMITTED) == before


TINY = """\
runs = "runs"
tables = "lb"
committed = {committed}
algos = ["dql"]
datasets = ["{ds}"]
seeds = "0-1"
[settings]
num_updates = {n}
eval_every = 20
eval_episodes = 1
hidden = "32,32"
batch_size = 32
"""


@pytest.mark.slow
def test_submit_is_like_for_like_and_refuses_another_protocol(tmp_path):
    """A committed protocol of one tiny grid world: the same method under another name
    gets, seed for seed, the baseline's numbers; a changed protocol file is refused, and
    so are sweeps that would train beside its runs."""
    from tests._report_fixtures import GRID_DS, write_grid_dataset

    write_grid_dataset()
    proto, board = tmp_path / "board", tmp_path / "mine"
    proto.mkdir()
    path = proto / "protocol.toml"
    path.write_text(TINY.format(committed="true", ds=GRID_DS, n=40))
    assert run("sweep", "--protocol", str(path), "--quiet").exit_code == 0
    before, runs_before = tree_hash(proto), tree_hash(proto / "runs")
    res = run("submit", "--algo", NEW, "--protocol", str(path), "--seeds", "0", "--out",
              str(board), "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout[res.stdout.index("{"):])
    assert doc["label"].startswith(f"{NEW}: 1 of 1 datasets, seeds 0 (protocol ")
    assert doc["estimate"]["estimated_wall_s"] > 0 and doc["estimate"]["calibration"]
    stem = board / "leaderboard" / GRID_DS.replace("/", "__")
    table = json.loads(stem.with_name(stem.name + ".json").read_text())
    rows = {r["algo"]: r for r in table["rows"]}
    assert rows[NEW]["seeds"] == [0] and rows["dql"]["seeds"] == [0, 1]
    assert rows[NEW]["final"]["per_seed"][0] == rows["dql"]["final"]["per_seed"][0]
    md = stem.with_name(stem.name + ".md").read_text()
    assert f"- submission: {NEW}: 1 of 1 datasets, seeds 0" in md and "MIXED" not in md
    assert tree_hash(proto) == before  # the baselines were only read
    path.write_text(TINY.format(committed="true", ds=GRID_DS, n=60))
    one_line_error(run("submit", "--algo", NEW, "--protocol", str(path), "--out", str(board)),
                   f"submit refuses {GRID_DS}: {NEW} would train with 60 updates, the runs "
                   "there (dql seeds 0-1) have 40 updates")
    one_line_error(run("sweep", "--protocol", str(path), "--steps", "80", "--quiet"),
                   "is the committed protocol: a sweep with --steps 80 would train")
    # the file's own budget changed, its runs not deleted: the tables could not be built
    path.write_text(TINY.format(committed="false", ds=GRID_DS, n=60))
    one_line_error(run("sweep", "--protocol", str(path), "--algos", "bc", "--quiet"),
                   f"sweep refuses {GRID_DS} in {proto / 'runs'}: bc would train with 60 updates")
    assert tree_hash(proto / "runs") == runs_before  # refused before any cell


PYPROJECT = """\
[build-system]
requires = ["setuptools>=61"]
build-backend = "setuptools.build_meta"

[project]
name = "offbench-ddqn"
version = "0.1.0"
description = "Double DQN for offbench"
requires-python = ">=3.10"
dependencies = ["offbench"]

[project.entry-points."offbench.algos"]
ddqn = "offbench_ddqn:DoubleDQN"

[tool.setuptools]
packages = ["offbench_ddqn"]
"""

DDQN = '''\
"""Double DQN (van Hasselt, Guez & Silver, AAAI 2016) as an offbench plug-in.

    y = r + gamma (1 - d) [w Q_hat(s', argmax_a' Q(s', a')) + (1 - w) max_a' Q_hat(s', a')]

w = double_weight: 1 is Double DQN, 0 is DQN's max.
"""

from dataclasses import dataclass

from offbench.agents import AgentConfig, QAgent
from offbench.agents.config import option


@dataclass
class DoubleDQNConfig(AgentConfig):
    double_weight: float = option(1.0, "weight of the double-Q target (1: Double DQN, "
                                  "0: DQN's max)", lo=0.0, hi=1.0)


class DoubleDQN(QAgent):
    """DQL, but the online net picks the next action and the target net values it."""

    Config = DoubleDQNConfig
    stackable = True  # dim=-1 reductions only: stacked seeds train as one model

    def target(self, batch):
        q_hat = self.q_target(batch.next_obs)
        a_next = self.q(batch.next_obs).argmax(-1, keepdim=True)
        w = self.config.double_weight
        q_next = w * q_hat.gather(-1, a_next).squeeze(-1) + (1.0 - w) * q_hat.amax(-1)
        return batch.rewards + self.config.gamma * (1.0 - batch.terminated) * q_next
'''


def _venv_with_plugin(tmp_path: Path) -> Path:
    """A venv with the plug-in pip-installed (offline: no index, no build isolation); it
    sees this interpreter's packages and this checkout's offbench through a .pth file
    (--system-site-packages alone shows the base interpreter's, not this venv's)."""
    src = tmp_path / "offbench-ddqn"
    (src / "offbench_ddqn").mkdir(parents=True)
    (src / "pyproject.toml").write_text(PYPROJECT)
    (src / "offbench_ddqn" / "__init__.py").write_text(DDQN)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip",
                    str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig."
                              "get_paths()['purelib'])"], capture_output=True, text=True,
                             check=True).stdout.strip()
    Path(purelib, "_host.pth").write_text(f"{REPO}\n{sysconfig.get_paths()['purelib']}\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q",
                    "--no-deps", "--no-build-isolation", "--no-index", str(src)],
                   check=True, timeout=300, capture_output=True)
    return python


@pytest.mark.slow
def test_a_pip_installed_plugin_is_submitted_beside_the_committed_baselines(tmp_path):
    before = tree_hash(COMMITTED)
    python = _venv_with_plugin(tmp_path)
    out = tmp_path / "mine"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the venv alone
    proc = subprocess.run(
        [str(python), "-m", "offbench.cli", "submit", "--algo", "ddqn", "--protocol",
         str(PROTOCOL), "--datasets", f"{CART},{GRIDW}", "--seeds", "0-1", "--steps", "50",
         "--set", "double_weight=0.5", "--out", str(out), "--quiet"],
        capture_output=True, text=True, timeout=900, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    said = " ".join(proc.stdout.split())
    label = "ddqn: 2 of 27 datasets, seeds 0-1; not like for like: 50 updates vs the " \
            "protocol's 10000"
    assert label in said and "estimated wall time" in said and "(estimated" in said
    assert tree_hash(COMMITTED) == before  # leaderboards/ byte-identical
    board = out / "leaderboard"
    for did in (CART, GRIDW):
        stem = did.replace("/", "__")
        mine = json.loads((board / f"{stem}.json").read_text())
        committed = json.loads((COMMITTED / f"{stem}.json").read_text())
        assert label in mine["label"]
        rows = {r["algo"]: r for r in mine["rows"]}
        assert rows["ddqn"]["seeds"] == [0, 1] and rows["ddqn"]["num_updates"] == [50]
        for base in committed["rows"]:  # the committed rows, number for number
            assert rows[base["algo"]]["final"] == base["final"]
        assert f"- submission: {label}" in (board / f"{stem}.md").read_text()
    assert f"Submission: {label}" in (board / "README.md").read_text()
    assert "ddqn: 2 of 27 datasets" in (board / "site" / "index.html").read_text()
    config = json.loads(next(out.glob("runs/*/ddqn/seed0/config.json")).read_text())
    assert config["config"]["double_weight"] == 0.5
    assert config["algo_origin"] == {"distribution": "offbench-ddqn", "version": "0.1.0"}
