"""The grid worlds reach ``gym.make`` through Gymnasium's ``gymnasium.envs`` plugin entry
point, in fresh interpreters that never import offbench themselves (issue 13, item 8c).

Gymnasium 0.26-0.29 ran ``load_plugin_envs`` on ``import gymnasium``; 1.0 removed that
loader. The first test performs its steps for each plugin (load the entry point inside
``namespace(plugin.name)``, call it), so the entry point is checked as such a loader uses it.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import gymnasium

IDS = ("offbench/GridWorld-4x8-v0", "offbench/GridWorld-4x8-rowcol-v0")


def _fresh(code: str) -> str:
    """Run ``code`` in a new interpreter; returns its stdout (fails on any error)."""
    p = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return p.stdout


def test_the_entry_point_registers_both_grid_worlds_as_a_plugin_loader_would():
    out = _fresh("""
        import sys, warnings
        from importlib import metadata
        import gymnasium as gym
        from gymnasium.envs.registration import namespace

        assert "offbench" not in sys.modules
        (plugin,) = [e for e in metadata.entry_points(group="gymnasium.envs")
                     if e.value.startswith("offbench")]
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a second registration would warn
            with namespace(plugin.name):
                fn = plugin.load()
                fn()
            fn()
        assert "torch" not in sys.modules, "the plugin must stay cheap"
        for env_id in ("offbench/GridWorld-4x8-v0", "offbench/GridWorld-4x8-rowcol-v0"):
            env = gym.make(env_id)
            obs, _ = env.reset(seed=0)
            print(env_id, obs.shape[0], env.spec.max_episode_steps, env.action_space.n)
    """)
    assert out.splitlines() == ["offbench/GridWorld-4x8-v0 32 100 4",
                                "offbench/GridWorld-4x8-rowcol-v0 2 100 4"]


def test_gymnasium_1_module_prefix_makes_it_without_importing_offbench_first():
    out = _fresh("""
        import sys
        import gymnasium as gym

        env = gym.make("offbench:offbench/GridWorld-4x8-rowcol-v0")
        obs, _ = env.reset(seed=0)
        print(obs.tolist(), "torch" in sys.modules)
    """)
    assert out.split() == ["[0.0,", "0.0]", "False"]  # the start cell, top-left


def test_registration_is_idempotent_with_offbench_s_own():
    import offbench.envs

    before = {i: gymnasium.registry[i] for i in IDS}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        offbench.envs.register_envs()
        offbench.envs.register_envs()
    assert all(gymnasium.registry[i] is before[i] for i in IDS)
