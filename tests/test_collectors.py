"""The online-DQN collectors (dqlrnd, expert, medium), the grid world sampler and the
reference scores, on small budgets."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import offbench
from offbench.agents.dql import DQL
from offbench.collect import collect
from offbench.collect.online_dqn import DQNConfig, NoveltyBonus, OnlineDQN, RunningMeanStd
from offbench.collect.options import parse_options
from offbench.collect.recorder import EpisodeRecorder
from offbench.collect.refscores import expert_reference, normalized, reference_scores
from offbench.data import store
from offbench.data.integrity import check_dataset
from offbench.envs import GRIDWORLD_ID
from offbench.errors import OffbenchError

SMALL = {"learning_starts": "200", "train_freq": "1", "target_update": "100"}
TINY_TRAIN = {"train_steps": "1200", "eval_every": "400", "eval_episodes": "2",
              "learning_starts": "200"}


def test_running_mean_std_matches_numpy():
    x = np.random.default_rng(0).normal(3.0, 2.0, size=(500, 3))
    rms = RunningMeanStd((3,))
    for chunk in np.array_split(x, 7):
        rms.update(chunk)
    np.testing.assert_allclose(rms.mean, x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(rms.var, x.var(0), rtol=1e-4)


def test_epsilon_schedule_is_linear_then_flat():
    agent = OnlineDQN(4, 2, DQNConfig(eps_start=1.0, eps_end=0.1, eps_fraction=0.5), seed=0)
    assert agent.epsilon(0, 1000) == 1.0
    assert agent.epsilon(250, 1000) == pytest.approx(0.55)
    assert agent.epsilon(500, 1000) == pytest.approx(0.1)
    assert agent.epsilon(900, 1000) == pytest.approx(0.1)


def test_dqn_target_bootstraps_through_truncation_not_termination():
    """y = r + gamma (1 - terminated) max Q_hat(s'): with Q = 0 the loss shows the target."""
    torch.manual_seed(0)
    learner = OnlineDQN(2, 2, DQNConfig(batch_size=2, buffer_size=2, gamma=0.5), seed=0)
    agent = learner.agent
    assert isinstance(agent, DQL)  # the offline agent's update, fed online
    for p in agent.q_target.parameters():
        torch.nn.init.zeros_(p)
    agent.q_target[-1].bias.data[:] = torch.tensor([4.0, 6.0])  # max_a' Q_hat = 6 everywhere
    for p in agent.q.parameters():
        torch.nn.init.zeros_(p)  # Q = 0, so the Huber loss reveals |y|
    obs = np.zeros(2, np.float32)
    learner.replay.add(obs, 0, 1.0, obs, 0.0)  # truncated or running: y = 1 + 0.5 * 6 = 4
    learner.replay.add(obs, 1, 1.0, obs, 1.0)  # terminated: y = 1
    learner.rng = np.random.default_rng(0)
    sampled = learner.replay.sample(np.random.default_rng(0), 2).terminated.numpy()
    loss = float(learner.update()["loss"])
    ys = np.where(sampled == 1.0, 1.0, 4.0)
    assert loss == pytest.approx(np.mean(np.abs(ys) - 0.5))  # Huber for |y| >= 1
    assert agent.updates_done == learner.updates == 1


def test_target_copies_follow_env_steps_and_gradients_are_clipped():
    cfg = DQNConfig(batch_size=4, buffer_size=50, learning_starts=3, train_freq=2,
                    target_update=5, max_grad_norm=1e-3, hidden=8)
    learner = OnlineDQN(4, 2, cfg, seed=0)
    agent = learner.agent
    norms = []
    agent.q_opt.register_step_pre_hook(lambda *_: norms.append(
        torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in agent.q.parameters()]))))
    copies = []

    def same():
        return all(torch.equal(a, b) for a, b in zip(agent.q.parameters(),
                                                        agent.q_target.parameters(), strict=True))
    learner.run(gym.make("CartPole-v1"), 12, 0, on_step=lambda t: copies.append(same()) and False)
    assert learner.updates == 5  # env steps 4, 6, 8, 10, 12
    # Q_hat = Q before the first update, and from each copy (steps 5, 10) to the next update
    assert [t + 1 for t, c in enumerate(copies) if c] == [1, 2, 3, 5, 10, 11]
    assert max(float(n) for n in norms) <= 1e-3 * (1 + 1e-5)  # clipped before each step


def test_rnd_bonus_is_low_on_visited_states_and_high_on_new_ones():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    rnd = NoveltyBonus(4)
    visited = rng.normal(0.0, 0.3, size=(2000, 4)).astype(np.float32)
    rnd.obs_rms.update(visited)
    for _ in range(400):
        rnd.train_step(torch.as_tensor(visited[rng.integers(0, 2000, 64)]))
    far = rng.normal(0.0, 0.3, size=(200, 4)).astype(np.float32) + np.float32(1.5)
    assert rnd(visited[:200]).mean() * 3 < rnd(far).mean()


def test_explorer_bonus_falls_on_the_states_it_visits():
    """After a short DQN+RND run on CartPole, the bonus on states the explorer saw often is
    below the bonus on states it never reached."""
    env = gym.make("CartPole-v1")
    given = parse_options("dqlrnd", DQNConfig, {"rnd_weight": "0.1", **SMALL})
    agent = OnlineDQN(4, 2, DQNConfig.for_env("CartPole-v1", given), seed=0)
    rec = EpisodeRecorder()
    agent.run(env, 1000, 0, on_transition=rec.step, on_reset=rec.reset)
    seen = rec.arrays()["observations"]
    unvisited = np.array([[2.2, 2.5, 0.19, 2.5], [-2.2, -2.5, -0.19, -2.5],
                          [2.0, -2.0, -0.15, 3.0], [-2.0, 2.0, 0.15, -3.0]], np.float32)
    assert np.abs(seen[:, 0]).max() < 2.0  # these really were never visited
    assert np.median(agent.bonus(seen)) < agent.bonus(unvisited).min()


def test_dqlrnd_collect_records_clean_episodes_and_is_reproducible():
    a = collect("CartPole-v1", "dqlrnd", 1500, 3, "t/dqlrnd-v0", options=SMALL)
    b = collect("CartPole-v1", "dqlrnd", 1500, 3, "t/dqlrnd-v1", options=SMALL)
    c = collect("CartPole-v1", "dqlrnd", 1500, 4, "t/dqlrnd-v2", options=SMALL)
    da, db, dc = (offbench.load_dataset(x) for x in (a, b, c))
    for ds in (da, db, dc):
        check_dataset(ds)
        assert len(ds) == 1500
    assert da.terminations.sum() > 10  # CartPole falls over early on
    for name in ("observations", "actions", "rewards", "terminations", "truncations",
                 "episode_starts", "next_observations"):
        np.testing.assert_array_equal(getattr(da, name), getattr(db, name))
    man = [store.read_manifest(store.dataset_dir(x)) for x in (a, b, c)]
    assert man[0]["content_sha256"] == man[1]["content_sha256"] != man[2]["content_sha256"]
    recipe = da.metadata["recipe"]
    assert recipe["algorithm_name"] == "dqlrnd" and recipe["dqn"]["rnd_weight"] == 0.1
    assert recipe["dqn"]["learning_starts"] == 200  # CLI strings were coerced
    assert "--opt learning_starts=200" in recipe["command"]


def test_truncations_and_terminations_are_kept_apart():
    # 600 steps of a near-random explorer on MountainCar: only 200-step time limits end episodes
    did = collect("MountainCar-v0", "dqlrnd", 600, 0, "t/mc-v0", options=SMALL)
    ds = offbench.load_dataset(did)
    check_dataset(ds)
    assert ds.terminations.sum() == 0
    np.testing.assert_array_equal(np.flatnonzero(ds.truncations), [199, 399, 599])


def test_expert_and_medium_share_one_cached_training_run(monkeypatch):
    runs = []
    real_run = OnlineDQN.run
    monkeypatch.setattr(OnlineDQN, "run", lambda self, *a, **k: runs.append(1) or real_run(self, *a, **k))
    e = collect("CartPole-v1", "expert", 300, 0, "t/expert-v0", options=TINY_TRAIN)
    m = collect("CartPole-v1", "medium", 300, 0, "t/medium-v0", options=TINY_TRAIN)
    assert len(runs) == 1  # medium reused the cached checkpoints
    assert list((store.offbench_home() / "cache" / "online_dqn").glob("*.pt"))
    de, dm = offbench.load_dataset(e), offbench.load_dataset(m)
    for ds in (de, dm):
        check_dataset(ds)
        assert len(ds) == 300
    ce, cm = de.metadata["recipe"]["checkpoint"], dm.metadata["recipe"]["checkpoint"]
    evals = dict(de.metadata["recipe"]["training"]["evaluations"])
    assert sorted(evals) == [400, 800, 1200]
    assert ce["eval_return"] == max(evals.values())
    assert cm["step"] <= ce["step"]
    assert de.metadata["recipe"]["epsilon"] == 0.05
    # the same command again gives the same data (cache hit, seeded rollout)
    e2 = collect("CartPole-v1", "expert", 300, 0, "t/expert-v1", options=TINY_TRAIN)
    np.testing.assert_array_equal(offbench.load_dataset(e2).actions, de.actions)


def test_unknown_policy_option_is_one_clear_error():
    with pytest.raises(OffbenchError, match="unknown option 'rnd_wieght'.*rnd_weight"):
        collect("CartPole-v1", "dqlrnd", 100, 0, "t/x-v0", options={"rnd_wieght": "1"})


def test_gridworld_uniform_covers_a_fixed_subset_of_pairs():
    did = collect(GRIDWORLD_ID, "gridworld-uniform", 2000, 0, "t/grid-v0",
                  options={"coverage": "0.6"})
    ds = offbench.load_dataset(did)
    check_dataset(ds)
    grid = gym.make(GRIDWORLD_ID).unwrapped
    nxt, rew, terminal = grid.transition_table()
    s, s2 = grid.obs_to_state(ds.observations), grid.obs_to_state(ds.next_observations)
    np.testing.assert_array_equal(s2, nxt[s, ds.actions])
    np.testing.assert_array_equal(ds.rewards, rew[s, ds.actions])
    np.testing.assert_array_equal(ds.terminations, terminal[s2])
    np.testing.assert_array_equal(ds.truncations, ~terminal[s2])
    pairs = {(int(a), int(b)) for a, b in zip(s, ds.actions, strict=True)}
    valid = len(grid.decision_states()) * 4
    assert len(pairs) == round(0.6 * valid)
    assert pairs == {tuple(p) for p in ds.metadata["recipe"]["pairs"]}
    assert ds.num_episodes == 2000  # one-step episodes
    # the subset is fixed by the seed
    again = offbench.load_dataset(collect(GRIDWORLD_ID, "gridworld-uniform", 500, 0, "t/grid-v1",
                                          options={"coverage": "0.6"}))
    assert again.metadata["recipe"]["pairs"] == ds.metadata["recipe"]["pairs"]


def test_reference_scores_and_their_sources():
    mc = reference_scores("MountainCar-v0")
    assert mc["ref_min_score"] == -200.0  # a random car never reaches the flag in 200 steps
    assert mc["ref_max_score"] == pytest.approx(-100.849)
    assert "rl-baselines3-zoo" in mc["ref_max_source"] and "100 episodes" in mc["ref_min_source"]
    assert expert_reference("CartPole-v1")[0] == 500.0
    grid = gym.make(GRIDWORLD_ID).unwrapped
    hi, src = expert_reference(GRIDWORLD_ID)
    assert hi == -grid.shortest_path_length() and "optimal" in src
    refs = {"ref_min_score": -200.0, "ref_max_score": -100.0}
    assert normalized(-150.0, refs) == pytest.approx(50.0)
    with pytest.raises(OffbenchError, match="no documented expert reference"):
        expert_reference("FrozenLake-v1")
    with pytest.raises(OffbenchError, match="unknown environment"):
        reference_scores("NoSuchEnv-v0")


def test_expert_is_the_best_checkpoint_and_medium_the_first_near_half():
    from offbench.collect.dqlrnd import _select

    def run(scores):
        return {"evaluations": [{"step": i, "return": s, "normalized": s}
                                for i, s in enumerate(scores)],
                "snapshots": [{"id": i} for i in range(len(scores))]}

    picked = _select(run([10, 30, 45, 60, 100, 80, 100]))
    assert picked["expert"]["step"] == 4  # best, earliest of the tied 100s
    assert picked["medium"]["step"] == 2  # first within 10 points of 50
    assert picked["medium"]["state_dict"] == {"id": 2}
    picked = _select(run([0, 20, 100, 50]))
    assert picked["medium"]["step"] == 1  # nothing near 50 before the expert: the closest
