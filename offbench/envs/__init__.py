"""offbench's own Gymnasium environments; importing this module registers them.

``register_envs`` is also the target of offbench's ``gymnasium.envs`` entry point, the
plugin group Gymnasium 0.26-0.29 loaded on ``import gymnasium``. Gymnasium 1.0 removed
that loader; an installed offbench's startup hook (``_offbench_gym_hook``, via
``offbench_gym.pth``) calls ``register_envs`` right after ``import gymnasium`` instead.
From a source tree without install: ``import offbench`` or ``gym.make("offbench:ID")``.
"""

from __future__ import annotations

import gymnasium

from offbench.envs.extras import MissingExtraError, require_extra
from offbench.envs.gridworld import DEFAULT_LAYOUT, GridWorldEnv
from offbench.envs.minatar import MINATAR_GAMES, STICKY_ACTION_PROB, TIME_LIMIT
from offbench.envs.minigrid import MINIGRID_VARIANTS
from offbench.errors import InvalidInputError, UnknownIdError, did_you_mean

GRIDWORLD_ID = "offbench/GridWorld-4x8-v0"
# The same grid with normalized (row, col) observations, where nearby cells look alike.
GRIDWORLD_ROWCOL_ID = "offbench/GridWorld-4x8-rowcol-v0"
# env id -> the GridWorldEnv keyword arguments of that variant
GRIDWORLD_VARIANTS = {GRIDWORLD_ID: {}, GRIDWORLD_ROWCOL_ID: {"observation": "rowcol"}}


def register_envs() -> None:
    """Register offbench's environments with Gymnasium; a no-op for ids already there.

    Idempotent because it runs twice when Gymnasium loads the plugin (the import of this
    module registers, then the entry point calls this) and Gymnasium warns on a
    re-registration. The entry point is a string, so nothing heavy is imported here.
    """
    for env_id, kwargs in GRIDWORLD_VARIANTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="offbench.envs.gridworld:GridWorldEnv",
                max_episode_steps=100,
                kwargs=dict(kwargs),
            )
    # The entry point is a string: minigrid is imported only when such an env is made.
    for env_id, (minigrid_id, max_steps) in MINIGRID_VARIANTS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="offbench.envs.minigrid:make_image_env",
                max_episode_steps=max_steps,
                kwargs={"minigrid_id": minigrid_id},
            )
    # Every constructor argument is registered, so a dataset's env_spec cannot change the
    # sticky-action rate or the ramping that evaluation plays with (check_metadata refuses
    # kwargs that differ from the registered ones).
    for env_id, game in MINATAR_GAMES.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="offbench.envs.minatar:MinAtarEnv",
                max_episode_steps=TIME_LIMIT,
                kwargs={"game": game, "sticky_action_prob": STICKY_ACTION_PROB,
                        "difficulty_ramping": True},
            )


register_envs()

__all__ = ["DEFAULT_LAYOUT", "GRIDWORLD_ID", "GRIDWORLD_ROWCOL_ID", "GRIDWORLD_VARIANTS",
           "MINATAR_GAMES", "MINIGRID_VARIANTS", "GridWorldEnv", "MissingExtraError",
           "check_env_id", "make_env", "register_envs"]


def check_env_id(env_id: str, allow_import: bool = False) -> str:
    """``env_id`` if Gymnasium's registry knows it, else a one-line error.

    Gymnasium would import the module named before a ``:`` in ``module:Env-v0``; an id
    read from a downloaded dataset must never run code, so that needs ``allow_import``:
    the Python API's explicit opt-in for an id the caller typed (datasets that name such
    an id are refused as damaged when they load).
    """
    if not isinstance(env_id, str) or not env_id:
        raise InvalidInputError(f"environment id {env_id!r} is not a non-empty string")
    if ":" in env_id and not allow_import:
        raise InvalidInputError(
            f"environment id '{env_id}' would import the module "
            f"'{env_id.split(':', 1)[0]}'; offbench makes only environments registered with "
            "Gymnasium: import the package that registers it, or in Python pass "
            "allow_import=True if you trust it"
        )
    # An extra's envs (LunarLander, MiniGrid, MinAtar) say which pip to run, before Gymnasium's
    # own hint (``gymnasium[box2d]``) or an unknown-id error; importing minigrid registers its ids.
    require_extra(env_id)
    if ":" not in env_id and env_id not in gymnasium.registry:
        raise UnknownIdError(
            f"unknown environment '{env_id}'.{did_you_mean(env_id, gymnasium.registry.keys())}"
            " Install the package that registers it"
        )
    return env_id


def make_env(env_id: str, allow_import: bool = False, **kwargs) -> gymnasium.Env:
    """A Gymnasium env with a Discrete action space, or one line saying why not."""
    check_env_id(env_id, allow_import)
    try:
        env = gymnasium.make(env_id, **kwargs)
    except gymnasium.error.Error as exc:
        raise UnknownIdError(f"cannot make environment '{env_id}' ({exc})") from None
    if not isinstance(env.action_space, gymnasium.spaces.Discrete):
        env.close()
        raise InvalidInputError(
            f"{env_id} has action space {env.action_space}, not Discrete; offbench is for "
            "discrete-action tasks only"
        )
    return env
