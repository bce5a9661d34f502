"""The conv encoder (``encoder=conv``, issue 27): every built-in algorithm trains on
MinAtar-shaped images (uint8 0/1, 10x10xC) through the same interface, a stacked seed's
numbers are the bits of that seed trained alone, and wrong uses are one line."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from offbench.agents import get_algo, make_config
from offbench.agents.base import NetAgent, Transitions
from offbench.agents.batched import stacked_agent
from offbench.agents.nets import ConvNet
from offbench.collect.recorder import EpisodeRecorder
from offbench.data import store
from offbench.errors import InvalidInputError
from offbench.runs import load_agent, read_json
from offbench.train.loop import train, train_stacked
from tests._agent_fixtures import install_cartpole
from tests._cli import one_line_error, run

SHAPE = (10, 10, 4)  # MinAtar's Breakout has 4 channels
ACTIONS = 6  # MinAtar's largest minimal action set (Seaquest)
ENV_ID = "OffbenchTest/Blink-v0"
SMALL = {"encoder": "conv", "hidden": (64,), "batch_size": 32, "num_updates": 40,
         "eval_every": 20, "eval_episodes": 2, "log_every": 10, "rnd_updates": 5,
         "rnd_hidden": (16,)}
ALGOS = ["dql", "cql", "iql", "diql", "bc", "bcq"]


class Blink(gym.Env):
    """Four lit pixels (one per channel) wandering on a 10x10 grid; 6 actions, 20 steps."""

    observation_space = gym.spaces.Box(0, 1, SHAPE, np.uint8)
    action_space = gym.spaces.Discrete(ACTIONS)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.integers(0, 10, size=(4, 2))
        return self._obs(), {}

    def step(self, action):
        reward = float(int(action) == self.pos[0, 0] % ACTIONS)
        self.pos = (self.pos + self.np_random.integers(-1, 2, size=(4, 2))) % 10
        return self._obs(), reward, bool(self.pos[1, 0] == 0 and action == 2), False, {}

    def _obs(self):
        img = np.zeros(SHAPE, np.uint8)
        img[self.pos[:, 0], self.pos[:, 1], np.arange(4)] = 1
        return img


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=Blink, max_episode_steps=20)


@pytest.fixture(scope="module")
def images():
    """A uint8 (N, 10, 10, 4) dataset of the Blink env (random actions, 600 steps)."""
    env, rng, rec = gym.make(ENV_ID), np.random.default_rng(0), EpisodeRecorder()
    obs, _ = env.reset(seed=0)
    rec.reset(obs)
    for _ in range(600):
        a = int(rng.integers(ACTIONS))
        obs, r, term, trunc, _ = env.step(a)
        rec.step(a, r, obs, term, trunc)
        if term or trunc:
            obs, _ = env.reset()
            rec.reset(obs)
    env.close()
    meta = {"env_id": ENV_ID, "algorithm_name": "random", "ref_min_score": 0.0,
            "ref_max_score": 20.0}
    return store.dataset_from_arrays("test/blink/random-v0", rec.arrays(),
                                     env.observation_space, env.action_space, meta)


def _cfg(algo, **kw):
    cls = get_algo(algo)
    names = {f.name for f in dataclasses.fields(cls.Config)}
    return make_config(cls, {k: v for k, v in {**SMALL, **kw}.items() if k in names})


def _flat(tree, prefix=""):
    """Every tensor of a (nested) state dict, by path."""
    if isinstance(tree, torch.Tensor):
        return {prefix: tree}
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, list | tuple):
        items = enumerate(tree)
    else:
        return {}
    return {k: v for key, sub in items for k, v in _flat(sub, f"{prefix}/{key}").items()}


def _same_bits(a, b):
    fa, fb = _flat(a), _flat(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        assert fa[k].dtype == fb[k].dtype and fa[k].shape == fb[k].shape, k
        assert fa[k].numpy().tobytes() == fb[k].numpy().tobytes(), k


@pytest.mark.parametrize("algo, extra", [(a, {}) for a in ALGOS]
                         + [("iql", {"policy": "awr"}), ("diql", {"alpha_norm": "dataset"})])
def test_stacked_seeds_are_the_bits_of_seeds_alone(algo, extra, images):
    """Seed k of a stack of 3 against seed k alone, which the train loop runs as a stack
    of one: the same metrics, weights and Adam moments, bit for bit."""
    data = Transitions.from_dataset(images)
    assert data.obs.shape == (600, 400) and data.obs.dtype == torch.float32
    cls, seeds = get_algo(algo), [3, 0, 5]
    configs = [dataclasses.replace(_cfg(algo, **extra), seed=s) for s in seeds]
    stack = stacked_agent(cls, configs, 400, ACTIONS, SHAPE)
    assert isinstance(stack.agent.q, ConvNet)
    assert stack.agent.q.conv.weight.shape == (3, 16, 4, 3, 3)
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    pre = stack.agent.pretrain(data, gens) if hasattr(stack.agent, "pretrain") else {}
    stacked_metrics = [stack.agent.update(data.sample(32, gens)) for _ in range(4)]
    parts = stack.seed_states()
    probe = data.obs[:50]
    stacked_act = stack.agent.act(probe.expand(3, -1, -1))
    for k in (0, 2):
        alone = stacked_agent(cls, configs[k:k + 1], 400, ACTIONS, SHAPE)
        gen = [torch.Generator().manual_seed(seeds[k])]
        if pre:
            rnd_loss = alone.agent.pretrain(data, gen)["rnd_loss"]
            assert rnd_loss[0].item() == pre["rnd_loss"][k].item()
        for metrics in stacked_metrics:
            mine = alone.agent.update(data.sample(32, gen))
            assert mine.keys() == metrics.keys()
            for name, value in mine.items():
                assert value[0].numpy().tobytes() == metrics[name][k].numpy().tobytes(), name
        _same_bits(parts[k], alone.seed_states()[0])  # weights, Adam moments, RND buffers
        # A seed's state is a plain one-seed agent's (nn.Conv2d, nn.Linear), as a run
        # folder's checkpoint is loaded, and it acts as it did in the stack.
        plain = cls(configs[k], 400, ACTIONS, obs_shape=SHAPE)
        plain.load_state_dict(parts[k])
        assert isinstance(plain.q.conv, torch.nn.Conv2d)
        assert torch.equal(plain.act(probe), stacked_act[k])
    assert len({m["loss"][0].item() for m in stacked_metrics}) > 1  # it really trained
    assert len(set(stacked_metrics[-1]["loss"].tolist())) == 3  # three different seeds


def test_conv_forward_by_hand():
    """A 3x4 image of 2 channels: the conv sees channels last, flattens (c, y, x)."""
    ch0 = [[1, 0, 0, 1], [0, 1, 0, 0], [1, 1, 0, 0]]
    ch1 = [[0, 0, 1, 0], [0, 0, 1, 1], [0, 0, 0, 0]]
    image = torch.tensor(np.stack([ch0, ch1], axis=-1), dtype=torch.uint8)  # (3, 4, 2)
    net = ConvNet((3, 4, 2), 2, hidden=())
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.conv.weight[0, 0] = 1.0  # out 0: the sum of channel 0 in the window
        net.conv.weight[1, 1, 1, 1] = 1.0  # out 1: the window's centre in channel 1
        net.conv.bias[2] = -1.0  # out 2: ReLU(-1) = 0
        net.conv.bias[3] = 0.5  # out 3: 0.5 everywhere
        net.conv.weight[4, 1, 0, 2] = -1.0  # out 4: ReLU(-top-right of channel 1) = 0
        head = net.head[0]
        head.weight[0] = 1.0  # sum of the features
        head.weight[1, 3] = 2.0  # 2 x feature 3 = out 1 at window x=1
        head.bias[1] = 1.0
    # Windows x=0 and x=1: out 0 = (4, 3), out 1 = (0, 1), out 3 = (0.5, 0.5), the rest 0.
    features = [4.0, 3.0, 0.0, 1.0, 0.0, 0.0, 0.5, 0.5] + [0.0] * 24
    assert net.head[0].in_features == 32
    flat_row = image.reshape(1, -1).float()  # how agents pass observations
    out = net(flat_row)
    assert out.tolist() == [[sum(features), 2 * 1.0 + 1.0]]
    assert torch.equal(net(image.unsqueeze(0).float()), out)  # the image itself, too
    stacked = ConvNet((3, 4, 2), 2, hidden=(), stack_size=2)  # two seeds with these weights
    with torch.no_grad():
        for mine, one in zip(stacked.parameters(), net.parameters(), strict=True):
            mine.copy_(torch.stack([one, one]))
    assert torch.equal(stacked(flat_row.expand(2, 1, -1)), torch.stack([out, out]))


def test_trained_conv_runs_checkpoint_reload_and_stack_exactly(images, tmp_path):
    """Through the train loop: stacked and alone write the same logs; the checkpoint of a
    conv run reloads (load_agent rebuilds the conv from the env's shape) to the same Q."""
    configs = [dataclasses.replace(_cfg("dql"), seed=s) for s in (0, 1)]
    dirs = [tmp_path / "stacked" / str(s) for s in (0, 1)]
    train_stacked("dql", images, configs, dirs, quiet=True)
    alone = tmp_path / "alone"
    train("dql", images, configs[1], alone, quiet=True)
    for name in ("metrics.jsonl", "evals.jsonl"):
        assert (dirs[1] / name).read_bytes() == (alone / name).read_bytes(), name
    assert read_json(alone / "config.json")["config"]["encoder"] == "conv"
    agent = load_agent(alone)
    assert isinstance(agent.q, ConvNet) and agent.updates_done == 40
    again = load_agent(dirs[1])
    obs = torch.as_tensor(images.observations[:20])
    assert torch.equal(agent.q_values(obs), again.q_values(obs))


def test_an_unknown_encoder_is_one_line():
    with pytest.raises(InvalidInputError, match="^encoder='cnn': choose one of mlp, conv$"):
        make_config(get_algo("dql"), {"encoder": "cnn"})


@pytest.mark.parametrize("shape", [(4,), None, (2, 10, 4), (10, 10)])
def test_conv_on_observations_that_are_no_image_is_one_line(shape):
    cfg = _cfg("iql")
    with pytest.raises(InvalidInputError, match="encoder=conv needs image observations "
                                                r"\(height, width, channels\)"):
        stacked_agent(get_algo("iql"), [cfg], 4, 2, shape)


def test_an_agent_whose_init_ignores_the_encoder_is_refused():
    class OwnInit(NetAgent):  # builds its nets without obs_shape and does not vouch
        stackable = True

        def __init__(self, config, obs_dim, num_actions, stack_size=None):
            super().__init__(config, obs_dim, num_actions, stack_size)

        def update(self, batch):
            return {}

    make_config(OwnInit, {"hidden": "8"})  # the default encoder is fine
    with pytest.raises(InvalidInputError, match=r"OwnInit does not implement encoder='conv' "
                                                r"\(OwnInit.__init__ does not list 'encoder'"):
        make_config(OwnInit, {"encoder": "conv"})


@pytest.mark.parametrize("value, pattern", [
    ("conv", "encoder=conv needs image observations (height, width, channels), at least 3x3; "
             "these observations have shape (4,): use encoder=mlp"),
    ("cnn", "encoder='cnn': choose one of mlp, conv"),
])
def test_cli_refuses_a_bad_encoder_in_one_line(value, pattern, tmp_path):
    dataset_id = install_cartpole(steps=300)
    out = tmp_path / "runs"
    one_line_error(run("eval", "--algo", "dql", "--dataset", dataset_id, "--set",
                       f"encoder={value}", "--out", str(out), "--quiet"), pattern)
    assert not out.exists() or not any(out.rglob("config.json"))  # refused before any run
