"""A third-party method as a user ships it: Double DQN in its own installed package.

The package is written to a temporary folder with a ``.dist-info`` (its name, version and
``offbench.algos`` entry points, what ``pip install`` would leave), put on ``sys.path`` in
this process and on ``PYTHONPATH`` for CLI subprocesses. Nothing in offbench names it:
it must pass the contract every built-in passes, train stacked seeds bit-exactly, and
run through ``offbench eval --algo ddqn``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from offbench.agents import get_algo, make_config, spec
from offbench.agents.registry import algo_origin
from offbench.errors import InvalidInputError
from tests import test_agents, test_batched, test_losses
from tests._agent_fixtures import cartpole_dataset, install_cartpole
from tests._cli import one_line_failure, run_subprocess
from tests._docs import docs_text

# The docs' "Writing a new method" listing, verbatim (test_docs_show_this_listing).
DDQN = '''\
"""Double DQN (van Hasselt, Guez & Silver, AAAI 2016) as an offbench plugin.

    y = r + gamma (1 - d) Q_hat(s', argmax_a' Q_theta(s', a'))
"""

from offbench.agents import QAgent


class DoubleDQN(QAgent):
    """DQL, but the online net picks the next action and the target net values it."""

    stackable = True  # dim=-1 reductions only: stacked seeds train as one model

    def target(self, batch):
        a_next = self.q(batch.next_obs).argmax(-1, keepdim=True)
        q_next = self.q_target(batch.next_obs).gather(-1, a_next).squeeze(-1)
        return batch.rewards + self.config.gamma * (1.0 - batch.terminated) * q_next
'''

# Mistakes a plugin author makes, shipped in the same package.
BROKEN = '''\
from offbench.agents import QAgent


class BadInit(QAgent):
    def __init__(self, config):  # offbench passes obs_dim and num_actions too
        super().__init__(config, 4, 2)


class OwnUpdate(QAgent):  # a rewritten update that neither uses huber nor lists it
    def update(self, batch):
        loss = (self.q(batch.obs).amax(-1) - batch.rewards).pow(2).mean(-1)
        self.step(self.q_opt, loss)
        self.after_update()
        return {"loss": loss.detach()}
'''

DIST, VERSION = "offbench-ddqn", "0.3.1"
ENTRY_POINTS = """\
[offbench.algos]
ddqn = offbench_ddqn.ddqn:DoubleDQN
ddqn-badinit = offbench_ddqn.broken:BadInit
ddqn-own-update = offbench_ddqn.broken:OwnUpdate
"""


@pytest.fixture(scope="module")
def plugin(tmp_path_factory):
    """The installed plugin's folder (what a site-packages entry would hold)."""
    root = tmp_path_factory.mktemp("site")
    pkg = root / "offbench_ddqn"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "ddqn.py").write_text(DDQN)
    (pkg / "broken.py").write_text(BROKEN)
    info = root / f"offbench_ddqn-{VERSION}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {DIST}\nVersion: {VERSION}\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    (info / "top_level.txt").write_text("offbench_ddqn\n")
    sys.path.insert(0, str(root))
    yield root
    sys.path.remove(str(root))
    for name in [m for m in sys.modules if m.startswith("offbench_ddqn")]:
        del sys.modules[name]


def test_the_listing_is_short():
    assert len(DDQN.splitlines()) <= 25


@pytest.mark.parametrize("check", test_agents.CONTRACT, ids=lambda f: f.__name__)
def test_the_plugin_passes_the_agent_contract(plugin, check):
    check("ddqn")


def test_the_plugin_is_found_and_attributed_to_its_package(plugin):
    s = spec("ddqn")
    assert (s.entry_point, s.stackable, s.has_q_values) == (
        "offbench_ddqn.ddqn:DoubleDQN", True, True)
    assert algo_origin(get_algo("ddqn")) == {"distribution": DIST, "version": VERSION}


def test_a_seed_of_stacked_double_dqn_is_the_seed_alone(plugin, tmp_path):
    test_batched.test_seed_i_of_a_stacked_run_is_seed_i_trained_alone(
        "ddqn", cartpole_dataset(steps=2000), tmp_path)


def test_double_dqn_target_by_hand(plugin):
    q, q_hat = test_losses.Q, test_losses.Q_HAT
    # Q_theta picks the next action (argmax of rows 1, 2, 0: 0, 0, 1), Q_hat values it.
    a_next = [max(range(2), key=lambda a, s2=s2: q[s2][a]) for *_, s2, _ in
              test_losses.TRANSITIONS]
    assert a_next == [0, 0, 1]
    targets = [r + test_losses.GAMMA * (1 - d) * q_hat[s2][a]
               for (_, _, r, s2, d), a in zip(test_losses.TRANSITIONS, a_next, strict=True)]
    assert targets == pytest.approx([1.9, 0.0, -1.0])  # DQN's max target: 4.6, 0, 0.8
    m = test_losses._agent("ddqn").update(test_losses._batch())
    assert float(m["td_loss"]) == pytest.approx(test_losses._td(targets))
    assert float(m["td_loss"]) != pytest.approx(test_losses._td(test_losses._dqn_targets()))


def test_shared_options_reach_a_plugin_that_only_writes_the_target(plugin):
    cfg = make_config(get_algo("ddqn"), {"huber": "true", "target_update": "hard",
                                         "target_every": "50"})
    assert (cfg.huber, cfg.target_update, cfg.target_every) == (True, "hard", 50)
    with pytest.raises(InvalidInputError, match="OwnUpdate does not implement huber=True"):
        make_config(get_algo("ddqn-own-update"), {"huber": "true"})


def _eval(*args, **kwargs):
    return run_subprocess("eval", "--steps", "200", "--eval-every", "100", "--eval-episodes",
                          "2", "--seeds", "0-1", "--set", "hidden=32,32", "--set",
                          "batch_size=64", "--quiet", *args, **kwargs)


def _env(plugin) -> dict[str, str]:
    return {"PYTHONPATH": os.pathsep.join([str(plugin), os.environ.get("PYTHONPATH", "")])}


def test_offbench_eval_trains_the_plugin(plugin, tmp_path):
    dataset_id = install_cartpole(steps=1500)
    proc = _eval("--algo", "ddqn", "--dataset", dataset_id, "--out", tmp_path, "--json",
                 env=_env(plugin))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert [r["seed"] for r in doc["runs"]] == [0, 1]
    assert [r["stacked_seeds"] for r in doc["runs"]] == [2, 2]
    config = json.loads((Path(doc["runs"][0]["run_dir"]) / "config.json").read_text())
    assert config["algo"] == "ddqn"
    assert config["algo_class"] == "offbench_ddqn.ddqn:DoubleDQN"
    assert config["algo_origin"] == {"distribution": DIST, "version": VERSION}


@pytest.mark.parametrize("algo, extra, pattern", [
    ("ddqn-badinit", (), "cannot build offbench_ddqn.broken:BadInit(config) (too many "
     "positional arguments): offbench builds agents as Agent(config, obs_dim, num_actions[, "
     "stack_size])"),
    ("ddqn-own-update", ("--set", "huber=true"), "OwnUpdate does not implement huber=True "
     "(OwnUpdate.update does not list 'huber' in its supports); leave huber at its default "
     "False"),
])
def test_plugin_mistakes_are_one_line(plugin, tmp_path, algo, extra, pattern):
    dataset_id = install_cartpole(steps=500)
    proc = _eval("--algo", algo, "--dataset", dataset_id, "--out", tmp_path, *extra,
                 env=_env(plugin))
    one_line_failure(proc, pattern)
    assert not any(tmp_path.rglob("config.json"))  # refused before any run was started


def test_docs_show_this_listing():
    assert DDQN.strip() in docs_text()  # docs/agents.md, "Writing a new method"
