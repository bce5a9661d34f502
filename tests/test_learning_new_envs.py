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
# dql, iql and diql are not here: at budgets up to 10000 updates (default nets) no LunarLander
# dataset lifts them reliably over -100. Measured final returns, seeds 0, 1 (2):
# medium 3000 updates dql -224, iql -193, diql -277 (seed 0); dqlrnd 6000 dql -117, -471,
# iql 52, -225, diql -52 (seed 0); random 6000 dql -106, -86, iql -153, -123; random 2000
# diql -64, -165 (64); random 10000 dql -186, -132, diql -90, -195. A bar they all clear
# would not tell learning from chance.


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
