"""The agent contract, for every registered algorithm and a toy agent from outside offbench."""

from __future__ import annotations

import io
import math
import re

import pytest
import torch

from offbench.agents import ALGOS, AlgoSpec, config_options, get_algo, make_config, spec
from offbench.agents import registry as reg
from offbench.errors import InvalidInputError, OffbenchError, UnknownIdError
from tests._agent_fixtures import tiny_batch_source

EXTERNAL = "tests._agent_fixtures:ToyAgent"
ALL = [*ALGOS, EXTERNAL]
OBS_DIM, NUM_ACTIONS = 4, 3


def _make(name: str, seed: int = 0, **extra):
    cls = get_algo(name)
    names = {o["name"] for o in config_options(cls.Config)}
    wanted = {"hidden": (32, 32), "batch_size": 32, "rnd_updates": 50, "rnd_hidden": (32,),
              "seed": seed, **extra}
    cfg = make_config(cls, {k: v for k, v in wanted.items() if k in names})
    torch.manual_seed(seed)
    agent = cls(cfg, OBS_DIM, NUM_ACTIONS)
    data = tiny_batch_source(obs_dim=OBS_DIM, num_actions=NUM_ACTIONS)
    gen = torch.Generator().manual_seed(seed)
    if callable(getattr(agent, "pretrain", None)):
        agent.pretrain(data, gen)
    return agent, data, gen


def _run(agent, data, gen, n: int) -> list[dict[str, float]]:
    return [{k: float(v) for k, v in agent.update(data.sample(32, gen)).items()}
            for _ in range(n)]


@pytest.mark.parametrize("name", ALL)
def test_update_returns_finite_float_metrics_with_a_loss(name):
    agent, data, gen = _make(name)
    metrics = agent.update(data.sample(32, gen))
    assert "loss" in metrics
    for key, value in metrics.items():
        if isinstance(value, torch.Tensor):
            assert value.ndim == 0 and not value.requires_grad, key
        assert math.isfinite(float(value)), key


def _outputs(agent, obs):
    """Q(s, .) for a Q-learner, the policy logits for BC: what ``act`` takes the argmax of."""
    return agent.q_values(obs) if hasattr(agent, "q_values") else agent.logits(obs)


@pytest.mark.parametrize("name", ALL)
def test_act_and_outputs_shapes(name):
    agent, data, _ = _make(name)
    obs = data.obs[:7]
    q = _outputs(agent, obs)
    a = agent.act(obs)
    assert q.shape == (7, NUM_ACTIONS)
    assert a.shape == (7,) and a.dtype == torch.int64
    assert ((a >= 0) & (a < NUM_ACTIONS)).all()
    assert agent.act(obs.numpy().astype("float64")).tolist() == a.tolist()  # numpy from envs


@pytest.mark.parametrize("name", ALL)
def test_state_dict_round_trip_gives_identical_actions(name):
    agent, data, gen = _make(name, seed=0)
    _run(agent, data, gen, 30)
    buf = io.BytesIO()
    torch.save(agent.state_dict(), buf)
    buf.seek(0)
    clone, _, _ = _make(name, seed=1)
    obs = torch.randn(200, OBS_DIM, generator=torch.Generator().manual_seed(5))
    assert not torch.equal(_outputs(clone, obs), _outputs(agent, obs))
    clone.load_state_dict(torch.load(buf, weights_only=False))
    assert torch.equal(clone.act(obs), agent.act(obs))
    assert torch.equal(_outputs(clone, obs), _outputs(agent, obs))
    # optimizer state came along too: both continue identically
    g1, g2 = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    assert _run(agent, data, g1, 5) == _run(clone, data, g2, 5)


@pytest.mark.parametrize("name", ALL)
def test_same_seed_gives_identical_metrics(name):
    first = _run(*_make(name, seed=3), 25)
    second = _run(*_make(name, seed=3), 25)
    other = _run(*_make(name, seed=4), 25)
    assert first == second
    assert first != other


@pytest.mark.parametrize("name", ALL)
def test_a_few_hundred_updates_reduce_the_loss(name):
    from offbench.agents.base import NetAgent

    faster = issubclass(get_algo(name), NetAgent)  # Adam at 3e-4 needs more than 300 steps
    agent, data, gen = _make(name, lr=1e-3) if faster else _make(name)
    losses = [m["loss"] for m in _run(agent, data, gen, 300)]
    assert sum(losses[-30:]) / 30 < 0.7 * sum(losses[:30]) / 30


# The contract every agent passes, built in or not: tests/test_plugins.py runs the same
# functions on a plugin installed through the ``offbench.algos`` entry-point group.
CONTRACT = [test_update_returns_finite_float_metrics_with_a_loss, test_act_and_outputs_shapes,
            test_state_dict_round_trip_gives_identical_actions,
            test_same_seed_gives_identical_metrics, test_a_few_hundred_updates_reduce_the_loss]


def test_loading_another_agents_state_is_one_clear_error():
    dql, _, _ = _make("dql")
    iql, _, _ = _make("iql")
    with pytest.raises(OffbenchError, match="another agent"):
        iql.load_state_dict(dql.state_dict())
    small, _, _ = _make("dql", hidden=(8,))
    with pytest.raises(OffbenchError, match="network size"):
        small.load_state_dict(dql.state_dict())


@pytest.mark.usefixtures("without_plugins")
def test_unknown_algo_gets_did_you_mean():
    with pytest.raises(UnknownIdError, match="Did you mean 'diql'"):
        get_algo("diqll")
    with pytest.raises(UnknownIdError, match="Did you mean 'cql'"):
        spec("cqll")


@pytest.mark.parametrize("path, match", [
    ("no_such_module_xyz:Agent", "cannot import"),
    ("tests._agent_fixtures:Missing", "has no 'Missing'"),
    ("tests._agent_fixtures:heuristic_action", "not an agent class"),
])
def test_bad_external_paths_are_clear(path, match):
    with pytest.raises(OffbenchError, match=match):
        get_algo(path)


def test_entry_point_plugins_are_found(monkeypatch):
    import offbench.agents as agents

    monkeypatch.setattr(reg, "_plugins", lambda: {"toy": EXTERNAL})
    assert agents.get_algo("toy").__name__ == "ToyAgent"
    assert agents.algo_names()[-1] == "toy"  # after the registered ones
    toy = spec("toy")
    assert (toy.entry_point, toy.stackable, toy.has_q_values) == (EXTERNAL, False, True)


def test_builtin_specs_are_the_one_source():
    assert list(ALGOS) == reg.builtin_names() == ["dql", "cql", "iql", "diql", "bc", "bcq"]
    for name in ALGOS:
        s = spec(name)
        cls = s.load()
        assert s.stackable == reg.own_stackable(cls) is True
        assert s.has_q_values == callable(getattr(cls, "q_values", None))
    assert not spec("bc").has_q_values and callable(get_algo("bc").logits)
    assert spec("dql").has_q_values


def test_path_spec_is_read_off_the_class():
    s = spec(EXTERNAL)
    assert (s.name, s.stackable, s.has_q_values, s.order) == (
        EXTERNAL, False, True, reg.UNREGISTERED_ORDER)
    assert s.load().__name__ == "ToyAgent"


def test_register_a_third_party_spec(monkeypatch):
    monkeypatch.setattr(reg, "_REGISTRY", dict(reg._REGISTRY))
    toy = reg.register(AlgoSpec("toy", EXTERNAL, has_q_values=True, order=2, label="Toy"))
    assert spec("toy") is toy and get_algo("toy").__name__ == "ToyAgent"
    assert reg.register(AlgoSpec("toy", EXTERNAL, order=2, label="Toy")) == toy  # same: fine
    assert reg.display_order(["bc", "zzz", "toy", "dql"]) == ["dql", "toy", "bc", "zzz"]
    with pytest.raises(InvalidInputError, match="already registered"):
        reg.register(AlgoSpec("toy", "offbench.agents.dql:DQL"))
    with pytest.raises(InvalidInputError, match="module:Class"):
        reg.register(AlgoSpec("other", "no_colon"))


def test_a_spec_cannot_promise_what_its_class_lacks(monkeypatch):
    monkeypatch.setattr(reg, "_REGISTRY", dict(reg._REGISTRY))
    reg.register(AlgoSpec("toy-stacked", EXTERNAL, stackable=True))
    with pytest.raises(InvalidInputError, match="stackable = True"):
        get_algo("toy-stacked")
    reg.register(AlgoSpec("bc-as-q", "offbench.agents.bc:BC"))
    with pytest.raises(InvalidInputError, match="no q_values"):
        get_algo("bc-as-q")


def test_make_config_parses_and_validates():
    cls = get_algo("diql")
    cfg = make_config(cls, {"hidden": "64,64", "lr": "1e-3", "huber": "true",
                            "alpha_norm": "dataset", "rnd_updates": "7"})
    assert (cfg.hidden, cfg.lr, cfg.huber, cfg.alpha_norm, cfg.rnd_updates) == (
        (64, 64), 1e-3, True, "dataset", 7)
    with pytest.raises(OffbenchError, match="Did you mean 'expectile'"):
        make_config(cls, {"expectle": "0.8"})
    with pytest.raises(OffbenchError, match="choose one of batch, dataset"):
        make_config(cls, {"alpha_norm": "running"})
    with pytest.raises(OffbenchError, match="expected a float"):
        make_config(cls, {"lr": "fast"})
    with pytest.raises(OffbenchError, match="--steps must be a positive integer"):
        make_config(cls, {"num_updates": 0})


@pytest.mark.parametrize("algo, key, value, match", [
    ("dql", "lr", "nan", "lr must be a finite number >= 0"),
    ("dql", "lr", -1e-3, "lr must be a finite number >= 0"),
    ("dql", "hidden", "-4", "hidden must be comma-separated integers from 1"),
    ("dql", "hidden", "0", "hidden must be comma-separated integers from 1"),
    ("dql", "hidden", "100000", "hidden must be comma-separated integers from 1 to 16384"),
    ("dql", "batch_size", 0, "batch_size must be an integer from 1 to 65536"),
    ("dql", "batch_size", "1000000000", "batch_size must be an integer from 1 to 65536"),
    ("dql", "target_every", "0", "target_every must be a positive integer"),
    ("dql", "gamma", "1.01", "gamma must be a number in [0, 1]"),
    ("dql", "tau_polyak", "0", "tau_polyak must be a number in (0, 1]"),
    ("dql", "threads", "0", "threads must be an integer from 1"),
    ("dql", "seed", -1, "seed must be an integer from 0"),
    ("dql", "device", "foo", "not a torch device"),
    ("dql", "huber", 3, "huber must be true or false"),
    ("iql", "expectile", "2", "expectile must be a number in (0, 1)"),
    ("iql", "expectile", "0", "expectile must be a number in (0, 1)"),
    ("iql", "awr_clip", "0", "awr_clip must be a finite number > 0"),
    ("cql", "cql_alpha", "-1", "cql_alpha must be a finite number >= 0"),
    ("diql", "rnd_lr", "inf", "rnd_lr must be a finite number >= 0"),
    ("diql", "rnd_hidden", "0", "rnd_hidden must be comma-separated integers"),
    ("diql", "rnd_updates", "-1", "rnd_updates must be an integer from 0"),
    ("bcq", "threshold", "1", "threshold must be a number in [0, 1)"),
    ("bcq", "threshold", "-0.1", "threshold must be a number in [0, 1)"),
    ("bcq", "logit_reg", "-1", "logit_reg must be a finite number >= 0"),
    ("iql", "policy", "argmax", "policy='argmax': choose one of awr, greedy"),
])
def test_config_fields_are_checked_against_their_bounds(algo, key, value, match):
    with pytest.raises(InvalidInputError, match=re.escape(match)):
        make_config(get_algo(algo), {key: value})


def test_bcq_takes_its_threshold_from_set_and_defaults_to_the_papers():
    cls = get_algo("bcq")
    cfg = make_config(cls, {})
    assert (cfg.threshold, cfg.logit_reg, cfg.huber) == (0.3, 0.01, True)  # Huber: BCQ's own
    assert make_config(cls, {"threshold": "0.1", "huber": "false"}).threshold == 0.1
    assert make_config(get_algo("dql"), {}).huber is False  # the shared default is untouched


def test_iql_extracts_its_policy_by_awr_unless_asked_for_greedy():
    cls = get_algo("iql")
    awr = cls(make_config(cls, {"hidden": (8,)}), 4, 3)
    greedy = cls(make_config(cls, {"hidden": (8,), "policy": "greedy"}), 4, 3)
    assert awr.config.policy == "awr" and hasattr(awr, "pi")
    assert greedy.config.policy == "greedy" and not hasattr(greedy, "pi")


def test_a_recorded_config_without_a_changed_field_reads_as_its_old_default():
    from offbench.agents.config import recorded_config

    cls = get_algo("iql")
    # A run recorded before IQL's default became AWR, without the field, acted greedily.
    assert make_config(cls, recorded_config(cls.Config, {"expectile": 0.8})).policy == "greedy"
    assert recorded_config(cls.Config, {"policy": "awr"})["policy"] == "awr"  # recorded wins
    assert recorded_config(get_algo("dql").Config, {"lr": 1e-3}) == {"lr": 1e-3}


def test_the_constructor_checks_too_and_normalizes():
    cls = get_algo("iql").Config
    with pytest.raises(InvalidInputError, match="expectile"):
        cls(expectile=1.5)
    with pytest.raises(InvalidInputError, match="lr must be"):
        cls(lr="fast")
    cfg = cls(hidden=[64, 64], gamma=1)  # as read back from config.json
    assert cfg.hidden == (64, 64) and isinstance(cfg.gamma, float)
    assert cls(lr=0.0).lr == 0.0  # a frozen net is legal (the hand-computed loss tests use it)


def test_cuda_is_refused_where_there_is_none():
    if torch.cuda.is_available():
        assert make_config(get_algo("dql"), {"device": "cuda"}).device == "cuda"
        return
    with pytest.raises(InvalidInputError, match="no CUDA"):
        make_config(get_algo("dql"), {"device": "cuda"})


def test_every_option_has_help():
    for name in ALGOS:
        for o in config_options(get_algo(name).Config):
            assert o["help"], f"{name}.{o['name']} has no help"


def test_diql_dataset_alpha_norm_clips_to_unit_interval():
    agent, data, _ = _make("diql", alpha_norm="dataset")
    lo, hi = float(agent.rnd.alpha_lo), float(agent.rnd.alpha_hi)
    assert 0 <= lo < hi
    alpha, dist = agent.alpha(data.obs, data.actions)
    assert torch.allclose(alpha, ((dist - lo) / (hi - lo)).clamp(0, 1))
    far_alpha, _ = agent.alpha(data.obs * 100, data.actions)
    assert far_alpha.mean() > alpha.mean()


def _saved(opt) -> io.BytesIO:
    buf = io.BytesIO()
    torch.save(opt.state_dict(), buf)
    buf.seek(0)
    return buf


def test_fused_adam_fast_path_is_torch_adam_bit_for_bit():
    from offbench.agents.nets import FusedAdam, mlp

    torch.manual_seed(0)
    a, b = mlp(4, 2, (16,)), mlp(4, 2, (16,))
    b.load_state_dict(a.state_dict())
    ref = torch.optim.Adam(a.parameters(), lr=1e-2, fused=True)
    fast = FusedAdam(b.parameters(), lr=1e-2, fused=True)
    for i in range(30):
        if i == 15:  # a checkpoint round trip in the middle replaces the state tensors
            fast.load_state_dict(torch.load(_saved(ref), weights_only=False))
        x = torch.randn(8, 4)
        for net, opt in ((a, ref), (b, fast)):
            opt.zero_grad()
            net(x).pow(2).sum().backward()
            opt.step()
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))
    assert float(fast.state_dict()["state"][0]["step"]) == 30


def test_fused_adam_runs_step_hooks():
    """The direct-kernel path must not skip a hook a user registers on the optimizer."""
    from offbench.agents.nets import FusedAdam, mlp

    net = mlp(4, 2, (8,))
    opt = FusedAdam(net.parameters(), lr=1e-2, fused=True)
    calls = []
    for i in range(3):
        if i == 2:
            opt.register_step_post_hook(lambda *a: calls.append(1))
        opt.zero_grad()
        net(torch.randn(5, 4)).sum().backward()
        opt.step()
    assert calls == [1]


def test_mlp_forward_and_grads_match_sequential():
    """MLP's direct-kernel, in-place-ReLU forward is nn.Sequential's, values and gradients."""
    from torch import nn

    from offbench.agents.nets import mlp

    torch.manual_seed(0)
    fast = mlp(4, 3, (16, 16))
    plain = nn.Sequential(*[type(m)() if isinstance(m, nn.ReLU) else m for m in fast])
    x = torch.randn(7, 4)
    out_fast, out_plain = fast(x), nn.Sequential.forward(plain, x)
    assert torch.equal(out_fast, out_plain)
    grads = []
    for out in (out_fast, out_plain):
        fast.zero_grad()
        out.pow(2).sum().backward()
        grads.append([p.grad.clone() for p in fast.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*grads, strict=True))
    assert list(fast.state_dict()) == ["0.weight", "0.bias", "2.weight", "2.bias",
                                       "4.weight", "4.bias"]


TOY_SPEC = AlgoSpec("toyspec", EXTERNAL, has_q_values=True, order=7, label="Toy")


def test_a_plugin_can_point_at_its_spec(monkeypatch):
    monkeypatch.setattr(reg, "_REGISTRY", dict(reg._REGISTRY))
    monkeypatch.setattr(reg, "_plugins", lambda: {"toyspec": "tests.test_agents:TOY_SPEC",
                                                  "misnamed": "tests.test_agents:TOY_SPEC"})
    assert spec("toyspec") == TOY_SPEC and get_algo("toyspec").__name__ == "ToyAgent"
    assert reg.display_label("toyspec") == "Toy"
    with pytest.raises(InvalidInputError, match="points at the spec of 'toyspec'"):
        spec("misnamed")


def _dql_variant(**attrs):
    """A user's DQL subclass with the given class attributes (methods included)."""
    from offbench.agents.dql import DQL

    return type("MyDQL", (DQL,), attrs)


def _own_update(self, batch):  # a rewritten update that knows nothing of huber or targets
    from offbench.agents.base import pick

    q = pick(self.q(batch.obs), batch.actions)
    loss = (q - batch.rewards).pow(2).mean(-1)
    self.step(self.q_opt, loss)
    return {"loss": loss.detach()}


@pytest.mark.parametrize("option, value", [("huber", True), ("target_update", "hard"),
                                           ("target_every", 10), ("tau_polyak", 0.5)])
def test_an_option_a_rewritten_update_does_not_vouch_for_is_refused(option, value):
    mine = _dql_variant(update=_own_update)
    with pytest.raises(InvalidInputError, match=re.escape(
            f"MyDQL does not implement {option}={value!r} (MyDQL.update does not list "
            f"'{option}' in its supports)")):
        make_config(mine, {option: value})
    make_config(mine, {"lr": 1e-3})  # options it does not touch stay free
    vouched = _dql_variant(update=_own_update, supports=(option,))
    assert getattr(make_config(vouched, {option: value}), option) == value


def test_options_follow_the_method_that_implements_them():
    # Only the target changes: the shared update and after_update still implement everything.
    only_target = _dql_variant(target=lambda self, batch: batch.rewards)
    make_config(only_target, {"huber": True, "target_update": "hard", "target_every": 5})
    # A new after_update vouches for the target options itself; huber stays QAgent's.
    own_copy = _dql_variant(after_update=lambda self: None)
    make_config(own_copy, {"huber": True})
    with pytest.raises(InvalidInputError, match=r"MyDQL.after_update does not list"):
        make_config(own_copy, {"target_update": "hard"})
    # Vouching is not inherited: a subclass of a vouching class that rewrites update again.
    cql_variant = type("MyCQL", (get_algo("cql"),), {"update": _own_update})
    make_config(get_algo("cql"), {"huber": True})
    with pytest.raises(InvalidInputError, match="MyCQL.update does not list 'huber'"):
        make_config(cql_variant, {"huber": True})


@pytest.mark.parametrize("name", ["cql", "iql", "diql", "bcq"])
def test_builtins_that_rewrite_update_implement_the_shared_options(name):
    cfg = make_config(get_algo(name), {"huber": True, "target_update": "hard",
                                       "target_every": 7, "tau_polyak": 0.1})
    assert (cfg.huber, cfg.target_update, cfg.target_every) == (True, "hard", 7)


def test_bc_refuses_the_q_learning_options_it_never_had():
    with pytest.raises(InvalidInputError, match="BC does not implement huber=True"):
        make_config(get_algo("bc"), {"huber": "true"})
    with pytest.raises(InvalidInputError, match="leave target_update at its default 'polyak'"):
        make_config(get_algo("bc"), {"target_update": "hard"})


def test_the_stacking_entry_refuses_ignored_options_too():
    from offbench.agents.batched import stacked_agent

    mine = _dql_variant(update=_own_update)
    cfg = mine.Config(huber=True, hidden=(8,))  # built directly, past make_config
    with pytest.raises(InvalidInputError, match="does not implement huber"):
        stacked_agent(mine, [cfg], OBS_DIM, NUM_ACTIONS)


def test_after_update_implements_hard_and_polyak_targets():
    hard, data, gen = _make("dql", target_update="hard", target_every=3, lr=1e-2)

    def same(agent):
        return all(torch.equal(a, b) for a, b in zip(agent.q.parameters(),
                                                     agent.q_target.parameters(), strict=True))

    assert same(hard)
    _run(hard, data, gen, 2)
    assert not same(hard)
    _run(hard, data, gen, 1)
    assert same(hard) and hard.updates_done == 3  # the copy at update 3
    polyak, data, gen = _make("dql", tau_polyak=0.25, lr=1e-2)
    before = [p.clone() for p in polyak.q_target.parameters()]
    _run(polyak, data, gen, 1)
    for old, new, online in zip(before, polyak.q_target.parameters(), polyak.q.parameters(),
                                strict=True):
        assert torch.allclose(new, 0.75 * old + 0.25 * online)


class _NoDims:
    Config = get_algo("dql").Config
    update = act = state_dict = load_state_dict = q_values = lambda self, *a: None

    def __init__(self, config):
        self.config = config


class _NoStackSize(_NoDims):
    stackable = True

    def __init__(self, config, obs_dim, num_actions):
        self.config = config


def test_a_wrong_constructor_is_one_line_naming_the_expected_one(monkeypatch):
    monkeypatch.setattr(reg, "_REGISTRY", dict(reg._REGISTRY))
    reg.register(AlgoSpec("nodims", "tests.test_agents:_NoDims"))
    expected = "offbench builds agents as Agent(config, obs_dim, num_actions[, stack_size])"
    with pytest.raises(InvalidInputError, match=re.escape(
            "cannot build tests.test_agents:_NoDims(config) (too many positional arguments): "
            + expected)):
        get_algo("nodims")
    with pytest.raises(InvalidInputError, match="unexpected keyword argument 'stack_size'"):
        get_algo("tests.test_agents:_NoStackSize")
    from offbench.agents.batched import stacked_agent

    with pytest.raises(InvalidInputError, match=re.escape(expected)):  # a class passed directly
        stacked_agent(_NoDims, [make_config(_NoDims, {})], OBS_DIM, NUM_ACTIONS)


def test_builtins_come_from_offbench_itself():
    assert all(reg.algo_origin(get_algo(name)) is None for name in ALGOS)
    assert reg.algo_origin(get_algo(EXTERNAL)) is None  # a module in a checkout, not installed
    import typer

    assert reg.algo_origin(typer.Typer) == {"distribution": "typer", "version": typer.__version__}


def test_a_q_agent_without_a_target_is_one_line_before_training():
    from offbench.agents.base import QAgent
    from offbench.agents.batched import stacked_agent

    empty = type("Empty", (QAgent,), {})
    with pytest.raises(InvalidInputError, match="Empty keeps QAgent's update but defines no "
                                                "target"):
        stacked_agent(empty, [make_config(empty, {"hidden": (8,)})], OBS_DIM, NUM_ACTIONS)
