"""Every algorithm's loss against values computed by hand on a 3-transition batch.

States are one-hot, networks are single linear layers (``hidden=()``) whose weights are
the Q / V tables below, and ``lr=0`` so the returned loss is exactly the loss at these
tables whatever order the internal steps run in.
"""

from __future__ import annotations

import math

import pytest
import torch

from offbench.agents import get_algo, make_config
from offbench.agents.base import Batch, expectile_loss
from offbench.agents.bcq import allowed_actions
from offbench.agents.cql import cql_penalty
from offbench.agents.diql import diql_target, minmax_normalize
from offbench.agents.dql import dql_target
from offbench.agents.iql import iql_target
from offbench.agents.rnd import RND
from tests._agent_fixtures import onehot_partial

GAMMA = 0.9
Q = [[1.0, 2.0], [3.0, -1.0], [0.5, 0.0]]  # Q_theta(s, a)
Q_HAT = [[2.0, 0.0], [1.0, 4.0], [-1.0, 3.0]]  # target network
V = [0.5, 2.0, 1.0]
# (s, a, r, s', terminated)
TRANSITIONS = [(0, 0, 1.0, 1, 0.0), (1, 1, 0.0, 2, 1.0), (2, 0, -1.0, 0, 0.0)]


def _batch() -> Batch:
    eye = torch.eye(3)
    s, a, r, s2, d = zip(*TRANSITIONS, strict=True)
    return Batch(eye[list(s)], torch.tensor(a), torch.tensor(r), eye[list(s2)], torch.tensor(d))


def _set_linear(seq: torch.nn.Sequential, table) -> None:
    layer = seq[0]
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(table).T)  # one-hot s picks row s of the table
        layer.bias.zero_()


def _agent(name: str, **overrides):
    cls = get_algo(name)
    cfg = make_config(cls, {"hidden": (), "lr": 0.0, "gamma": GAMMA, **overrides})
    agent = cls(cfg, 3, 2)
    _set_linear(agent.q, Q)
    if getattr(agent, "q_target", None) is not None:
        _set_linear(agent.q_target, Q_HAT)
    if hasattr(agent, "v"):
        _set_linear(agent.v, [[x] for x in V])
    return agent


def _mean(xs) -> float:
    return sum(xs) / len(xs)


def _dqn_targets() -> list[float]:
    return [r + GAMMA * (1 - d) * max(Q_HAT[s2]) for _, _, r, s2, d in TRANSITIONS]


def _td(targets) -> float:
    return _mean([(Q[s][a] - y) ** 2 for (s, a, *_), y in zip(TRANSITIONS, targets, strict=True)])


def _expectile(tau: float) -> float:
    us = [Q_HAT[s][a] - V[s] for s, a, *_ in TRANSITIONS]
    return _mean([abs(tau - (u < 0)) * u * u for u in us])


def test_dql_loss_by_hand():
    # targets: 1 + 0.9 * 4 = 4.6, 0 (terminal), -1 + 0.9 * 2 = 0.8
    assert _dqn_targets() == pytest.approx([4.6, 0.0, 0.8])
    m = _agent("dql").update(_batch())
    assert float(m["td_loss"]) == pytest.approx((12.96 + 1.0 + 0.09) / 3)
    assert float(m["loss"]) == pytest.approx(_td(_dqn_targets()))


def test_dql_huber_loss_by_hand():
    def huber(e):
        return 0.5 * e * e if abs(e) < 1 else abs(e) - 0.5

    errors = [Q[s][a] - y for (s, a, *_), y in zip(TRANSITIONS, _dqn_targets(), strict=True)]
    m = _agent("dql", huber=True).update(_batch())
    assert float(m["loss"]) == pytest.approx(_mean([huber(e) for e in errors]))


@pytest.mark.parametrize("cql_alpha", [1.0, 0.5])
def test_cql_loss_by_hand(cql_alpha):
    penalty = _mean([math.log(sum(math.exp(q) for q in Q[s])) - Q[s][a]
                     for s, a, *_ in TRANSITIONS])
    m = _agent("cql", cql_alpha=cql_alpha).update(_batch())
    assert float(m["cql_penalty"]) == pytest.approx(penalty)
    assert float(m["loss"]) == pytest.approx(_td(_dqn_targets()) + cql_alpha * penalty)


def test_iql_loss_by_hand():
    targets = [r + GAMMA * (1 - d) * V[s2] for _, _, r, s2, d in TRANSITIONS]
    m = _agent("iql", expectile=0.7).update(_batch())
    # u = 1.5, 2, -2: weights 0.7, 0.7, 0.3
    assert float(m["v_loss"]) == pytest.approx((0.7 * 2.25 + 0.7 * 4 + 0.3 * 4) / 3)
    assert float(m["v_loss"]) == pytest.approx(_expectile(0.7))
    assert float(m["td_loss"]) == pytest.approx(_td(targets))


def test_iql_awr_policy_loss_by_hand():
    agent = _agent("iql", policy="awr", awr_beta=2.0, awr_clip=5.0)
    logits = [[0.0, 1.0], [2.0, 0.0], [0.0, 0.0]]
    _set_linear(agent.pi, logits)
    expected = []
    for s, a, *_ in TRANSITIONS:
        w = min(math.exp(2.0 * (Q_HAT[s][a] - V[s])), 5.0)
        logp = logits[s][a] - math.log(sum(math.exp(x) for x in logits[s]))
        expected.append(-w * logp)
    m = agent.update(_batch())
    assert float(m["pi_loss"]) == pytest.approx(_mean(expected))
    assert agent.act(torch.eye(3)).tolist() == [1, 0, 0]  # argmax of the policy, not of Q


def _diql_with_rnd(w):
    """DIQL whose RND distance is |w[s'] + w[3 + a]| (linear nets, predictor at zero)."""
    agent = _agent("diql", rnd_hidden=(), rnd_out=1)
    with torch.no_grad():
        agent.rnd.predictor[0].weight.zero_()
        agent.rnd.predictor[0].bias.zero_()
        agent.rnd.target[0].weight.copy_(torch.tensor([w]))
        agent.rnd.target[0].bias.zero_()
    return agent


def test_diql_loss_by_hand():
    w = [1.0, 2.0, 3.0, 0.5, -4.0]
    a_max = [max(range(2), key=lambda a, s2=s2: Q_HAT[s2][a]) for *_, s2, _ in TRANSITIONS]
    dist = [abs(w[s2] + w[3 + a]) for (*_, s2, _), a in zip(TRANSITIONS, a_max, strict=True)]
    assert dist == [2.0, 1.0, 1.5]
    alpha = [(x - min(dist)) / (max(dist) - min(dist)) for x in dist]  # 1, 0, 0.5
    targets = [
        r + GAMMA * (1 - d) * (V[s2] + (1 - al) * (Q_HAT[s2][am] - V[s2]))
        for (_, _, r, s2, d), am, al in zip(TRANSITIONS, a_max, alpha, strict=True)
    ]
    assert targets == pytest.approx([2.8, 0.0, 0.125])
    m = _diql_with_rnd(w).update(_batch())
    assert float(m["rnd_dist"]) == pytest.approx(_mean(dist))
    assert float(m["alpha_mean"]) == pytest.approx(0.5)
    assert float(m["v_loss"]) == pytest.approx(_expectile(0.7))
    assert float(m["td_loss"]) == pytest.approx(_td(targets))


def test_bc_loss_by_hand():
    ce = [-(Q[s][a] - math.log(sum(math.exp(x) for x in Q[s]))) for s, a, *_ in TRANSITIONS]
    m = _agent("bc").update(_batch())
    assert float(m["loss"]) == pytest.approx(_mean(ce))
    assert float(m["accuracy"]) == pytest.approx(1 / 3)  # argmax Q = 1, 0, 0 vs actions 0, 1, 0


# BCQ's imitation logits. At threshold 0.3 (log 0.3 = -1.20): state 0 keeps only action 0
# (gap -2), state 1 keeps both (gap -0.5), state 2 only action 0 (gap -2).
G_LOGITS = [[1.0, -1.0], [0.0, 0.5], [0.0, -2.0]]


def _huber(e: float) -> float:
    return 0.5 * e * e if abs(e) < 1 else abs(e) - 0.5


def _bcq(**overrides):
    agent = _agent("bcq", **overrides)
    _set_linear(agent.imitation, G_LOGITS)
    return agent


@pytest.mark.parametrize("logit_reg", [0.01, 0.5])
def test_bcq_loss_by_hand(logit_reg):
    # s' = 1: both allowed, the online Q picks a' = 0 (3 > -1), valued by Q_hat: 1.0, where
    # DQN's max of Q_hat would take 4.0. s' = 0: only a' = 0 allowed (Q's argmax is 1):
    # Q_hat 2.0. So y = 1 + 0.9 * 1 = 1.9, 0 (terminal), -1 + 0.9 * 2 = 0.8.
    targets = [1.9, 0.0, 0.8]
    errors = [Q[s][a] - y for (s, a, *_), y in zip(TRANSITIONS, targets, strict=True)]
    assert errors == pytest.approx([-0.9, -1.0, -0.3])
    ce = [-(G_LOGITS[s][a] - math.log(sum(math.exp(x) for x in G_LOGITS[s])))
          for s, a, *_ in TRANSITIONS]
    reg = _mean([x * x for s, *_ in TRANSITIONS for x in G_LOGITS[s]])  # 6.25 / 6
    m = _bcq(logit_reg=logit_reg).update(_batch())
    assert float(m["td_loss"]) == pytest.approx((0.405 + 0.5 + 0.045) / 3)  # Huber, the default
    assert float(m["td_loss"]) == pytest.approx(_mean([_huber(e) for e in errors]))
    assert float(m["imitation_loss"]) == pytest.approx(_mean(ce))
    assert float(m["loss"]) == pytest.approx(_mean([_huber(e) for e in errors]) + _mean(ce)
                                             + logit_reg * reg)
    assert float(m["allowed_frac"]) == pytest.approx((0.5 + 1.0 + 0.5) / 3)
    squared = _bcq(huber=False).update(_batch())
    assert float(squared["td_loss"]) == pytest.approx(_td(targets))


def test_bcq_at_threshold_0_is_double_dqn():
    # Every action allowed: the online argmax a' = 0, 1, 1 at s' = 1, 2, 0 (Q_hat 1, -, 0).
    targets = [1.0 + GAMMA * 1.0, 0.0, -1.0 + GAMMA * 0.0]
    m = _bcq(threshold=0.0, huber=False).update(_batch())
    assert float(m["td_loss"]) == pytest.approx(_td(targets))
    assert float(m["allowed_frac"]) == 1.0


def test_bcq_acts_by_q_among_the_allowed_actions_only():
    eye = torch.eye(3)
    assert _bcq().act(eye).tolist() == [0, 0, 0]  # state 0: Q prefers 1, G rules it out
    assert _bcq(threshold=0.0).act(eye).tolist() == [1, 0, 0]  # plain argmax of Q
    assert _bcq(threshold=0.999).act(eye).tolist() == [0, 1, 0]  # G's most likely action


def test_allowed_actions_is_the_probability_ratio_test():
    g = torch.Generator().manual_seed(0)
    logits = 3 * torch.randn(500, 5, generator=g)
    probs = torch.softmax(logits, dim=-1)
    ratio = probs / probs.amax(-1, keepdim=True)
    for threshold in (0.05, 0.3, 0.9):
        mask = allowed_actions(logits, threshold)
        clear = (ratio - threshold).abs() > 1e-5  # off the boundary, where rounding decides
        assert torch.equal(mask[clear], (ratio > threshold)[clear])
        assert mask.any(-1).all()  # the most likely action is always kept
        assert mask.gather(-1, logits.argmax(-1, keepdim=True)).all()
    assert allowed_actions(logits, 0.0).all()
    # stacked (S, B, A) logits: the same mask per seed
    stacked = torch.stack([logits[:250], logits[250:]])
    assert torch.equal(allowed_actions(stacked, 0.3).reshape(500, 5), allowed_actions(logits, 0.3))


def test_expectile_loss_is_asymmetric():
    u = torch.tensor([2.0, -2.0])
    assert float(expectile_loss(u, 0.7)) == pytest.approx((0.7 * 4 + 0.3 * 4) / 2)
    assert float(expectile_loss(u, 0.5)) == pytest.approx(2.0)  # tau 0.5 = half the MSE


def test_cql_penalty_is_zero_only_for_a_certain_data_action():
    q = torch.tensor([[50.0, 0.0]])
    assert float(cql_penalty(q, torch.tensor([0]))) == pytest.approx(0.0, abs=1e-12)
    assert float(cql_penalty(q, torch.tensor([1]))) == pytest.approx(50.0)


def test_diql_target_is_iql_at_alpha_1_and_dql_at_alpha_0_exactly():
    g = torch.Generator().manual_seed(0)
    r, v, q = (torch.randn(1000, generator=g) for _ in range(3))
    d = (torch.rand(1000, generator=g) < 0.3).float()
    ones, zeros = torch.ones(1000), torch.zeros(1000)
    assert torch.equal(diql_target(r, d, 0.99, v, q, ones), iql_target(r, d, 0.99, v))
    assert torch.equal(diql_target(r, d, 0.99, v, q, zeros), dql_target(r, d, 0.99, q))


@pytest.mark.parametrize("alpha_value, twin", [(1.0, "iql"), (0.0, "dql")])
def test_diql_update_matches_iql_or_dql_at_the_alpha_ends(alpha_value, twin, monkeypatch):
    diql = _agent("diql")
    monkeypatch.setattr(diql, "alpha", lambda s, a: (torch.full((3,), alpha_value), s[:, 0]))
    other = _agent(twin)
    assert float(diql.update(_batch())["td_loss"]) == float(other.update(_batch())["td_loss"])


def test_minmax_normalize_and_its_degenerate_batch():
    assert minmax_normalize(torch.tensor([2.0, 1.0, 1.5])).tolist() == [1.0, 0.0, 0.5]
    # all distances equal: nothing says "close", so the conservative IQL end (alpha = 1)
    assert minmax_normalize(torch.tensor([0.3, 0.3])).tolist() == [1.0, 1.0]


def test_rnd_distance_is_larger_out_of_dataset_after_pretraining():
    data, mask = onehot_partial(num_states=24, num_actions=4, coverage=0.5)
    cls = get_algo("diql")
    torch.manual_seed(0)
    agent = cls(make_config(cls, {"batch_size": 64, "rnd_updates": 400}), 24, 4)
    eye = torch.eye(24)
    s_all = torch.arange(24).repeat_interleave(4)
    a_all = torch.arange(4).repeat(24)
    with torch.no_grad():
        before = agent.alpha(eye[s_all], a_all)[1].reshape(24, 4)
    agent.pretrain(data, torch.Generator().manual_seed(0))
    with torch.no_grad():
        dist = agent.alpha(eye[s_all], a_all)[1].reshape(24, 4)
    inside, outside = dist[torch.as_tensor(mask)], dist[~torch.as_tensor(mask)]
    assert outside.mean() > 3 * inside.mean()
    assert (outside.median() > inside.quantile(0.9))
    assert inside.mean() < 0.2 * before[torch.as_tensor(mask)].mean()  # it did learn the data


def test_rnd_is_generic_over_its_input():
    rnd = RND(in_dim=7, hidden=(16,), out_dim=4)
    x = torch.randn(5, 7)
    assert rnd(x).shape == (5,)
    with torch.no_grad():
        assert float(rnd.loss(x)) == pytest.approx(float(rnd(x).pow(2).mean()))
