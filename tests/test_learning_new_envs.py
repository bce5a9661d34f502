"""Learning on issue 15's LunarLander data, fetched from the bundled mirror as a fresh clone
would: the agents end far above a random policy (LunarLander-v3's ref_min_score, -192)."""

from __future__ import annotations

import pytest

import offbench
from offbench.agents import get_algo, make_config
from offbench.train import train

MEDIUM = "offbench/lunarlander/medium-v0"
RANDOM_RETURN = -191.96  # the dataset's ref_min_score: uniform random over 100 seeded episodes
# One evaluation, at the end: LunarLander episodes last up to 1000 steps.
LEARN = {"num_updates": 2000, "eval_every": 2000, "eval_episodes": 10}


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["cql", "bc"])
def test_algorithm_learns_lunarlander_medium_far_above_random(algo, tmp_path):
    """The data (a DQN checkpoint with epsilon 0.05) averages about -12. Measured at this
    budget (default nets, 10 episodes), final return for seeds 0, 1, 2:
    bc -10.3, -26.8, -16.9; cql -10.7, -33.1, -23.0. The bar, -100, sits over 90 above
    random and over 65 below the worst seed."""
    ds = offbench.load_dataset(MEDIUM, download=True)  # the bundled mirror, into tmp home
    assert ds.metadata["ref_min_score"] == pytest.approx(RANDOM_RETURN, abs=0.01)
    summary = train(algo, ds, make_config(get_algo(algo), LEARN), tmp_path / algo, quiet=True)
    assert summary["final_return"] > -100, summary


DQLRND = "offbench/lunarlander/dqlrnd-v0"
# The value learners need more updates than the imitation-like two, and the explorer's
# broader data: 10000 updates of a 2x64 net at lr 1e-3 (one evaluation at the end). At the
# leaderboard's default nets (2x256, lr 3e-4) no LunarLander dataset lifts them reliably
# over -100 within 10000 updates (final returns measured before: medium 3000 updates dql
# -224, iql -193, diql -277; expert 3000 dql -336, -344, -530, diql -446, -226, -372).
SMALL = {**LEARN, "num_updates": 10000, "eval_every": 10000, "hidden": (64, 64), "lr": 1e-3}


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dql", "iql", "diql"])
def test_value_learner_lifts_lunarlander_dqlrnd_far_above_random(algo, tmp_path):
    """Final returns at this setting, seeds 0-5 (2026-12-15): dql 5.1, -44.2, 93.0, -18.7,
    29.7, -15.2; iql 35.7, 78.9, 99.4, 75.9, 22.5, 46.9 (acting greedily on Q, its default
    then; seed 0 with AWR, its default since, passes too); diql -7.3, -21.6, 8.5, 6.3, 193.2,
    171.6. The bar, -120, sits over 70 above random and over 75 below the worst seed."""
    ds = offbench.load_dataset(DQLRND, download=True)
    assert ds.metadata["ref_min_score"] == pytest.approx(RANDOM_RETURN, abs=0.01)
    summary = train(algo, ds, make_config(get_algo(algo), SMALL), tmp_path / algo, quiet=True)
    assert summary["final_return"] > -120, summary
