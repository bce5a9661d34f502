"""The grid worlds reach ``gym.make`` in fresh interpreters that never import offbench
themselves (issue 13, item 8c).

Gymnasium 0.26-0.29 ran ``load_plugin_envs`` on ``import gymnasium``; 1.0 removed that
loader, so offbench installs a startup hook (``offbench_gym.pth`` runs
``_offbench_gym_hook``) that registers them once Gymnasium has been imported. The
entry-point test performs a 0.29 loader's steps for each plugin (load the entry point inside
``namespace(plugin.name)``, call it), so the entry point is checked as such a loader uses it.
"""

from __future__ import annotations

import site
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import gymnasium
import pytest

IDS = ("offbench/GridWorld-4x8-v0", "offbench/GridWorld-4x8-rowcol-v0")
REPO = Path(__file__).resolve().parents[1]
PTH = "offbench_gym.pth"


def _fresh(code: str, cwd: Path | None = None, *flags: str) -> str:
    """Run ``code`` in a new interpreter; returns its stdout (fails on any error)."""
    p = subprocess.run([sys.executable, *flags, "-c", textwrap.dedent(code)],
                       capture_output=True, text=True, timeout=120, cwd=cwd)
    assert p.returncode == 0, p.stderr
    return p.stdout


def test_the_entry_point_registers_both_grid_worlds_as_a_plugin_loader_would():
    out = _fresh("""
        import sys, warnings
        from importlib import metadata
        if "_offbench_gym_hook" in sys.modules:  # installed: test the entry point alone
            sys.modules["_offbench_gym_hook"].uninstall()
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


def _installed_pth() -> Path | None:
    dirs = [*site.getsitepackages(), site.getusersitepackages()]
    return next((Path(d, PTH) for d in dirs if Path(d, PTH).is_file()), None)


def test_plain_gym_make_works_in_a_fresh_interpreter_through_the_startup_hook(tmp_path):
    if _installed_pth() is None:
        pytest.skip(f"{PTH} is not in this interpreter's site-packages: offbench is not "
                    "installed here (run `pip install -e .`)")
    # Run outside the checkout, so nothing but the installed .pth can bring offbench in.
    out = _fresh("""
        import sys
        assert "_offbench_gym_hook" in sys.modules, "the .pth did not run"
        assert not {"offbench", "gymnasium", "numpy", "torch"} & set(sys.modules)
        import gymnasium as gym
        from _offbench_gym_hook import GymnasiumHook

        assert "offbench" in sys.modules, "importing gymnasium did not run the hook"
        assert GymnasiumHook not in sys.meta_path, "the hook stays after firing"
        for env_id in ("offbench/GridWorld-4x8-v0", "offbench/GridWorld-4x8-rowcol-v0"):
            env = gym.make(env_id)
            obs, _ = env.reset(seed=0)
            print(env_id, obs.shape[0], env.spec.max_episode_steps, "torch" in sys.modules)
    """, tmp_path)
    assert out.splitlines() == ["offbench/GridWorld-4x8-v0 32 100 False",
                                "offbench/GridWorld-4x8-rowcol-v0 2 100 False"]


def test_a_failing_offbench_never_breaks_gymnasium_s_import():
    # From the checkout, so the hook module is importable installed or not; a None entry
    # in sys.modules makes `import offbench.envs` raise ImportError.
    out = _fresh("""
        import sys
        sys.modules["offbench.envs"] = None
        import _offbench_gym_hook
        import gymnasium as gym

        env = gym.make("CartPole-v1")
        print("offbench/GridWorld-4x8-v0" in gym.registry, env.reset(seed=0)[0].shape,
              _offbench_gym_hook.GymnasiumHook in sys.meta_path)
    """, REPO)
    assert out.split() == ["False", "(4,)", "False"]


def test_importing_offbench_first_registers_once_and_the_hook_stands_aside():
    # -W error: a second registration of an id would warn, so it would fail here.
    out = _fresh("""
        import sys
        import _offbench_gym_hook
        import offbench
        import gymnasium as gym

        print(sorted(i for i in gym.registry if i.startswith("offbench/")),
              _offbench_gym_hook.GymnasiumHook in sys.meta_path)
    """, REPO, "-W", "error")
    assert out.split() == ["['offbench/GridWorld-4x8-rowcol-v0',", "'offbench/GridWorld-4x8-v0',",
                           *(f"'offbench/MinAtar-{game}-v0'," for game in (
                               "Asterix", "Breakout", "Freeway", "Seaquest", "SpaceInvaders")),
                           "'offbench/MiniGrid-DoorKey-5x5-image-v0',",
                           "'offbench/MiniGrid-FourRooms-image-v0']", "False"]
