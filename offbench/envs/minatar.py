"""MinAtar's five games (Young & Tian 2019) as offbench Gymnasium envs.

MinAtar is a miniature Atari: a 10x10 grid with one binary channel per kind of object
(Breakout 4 channels, Asterix 4, Freeway 7, SpaceInvaders 6, Seaquest 10). Each game is
registered as ``offbench/MinAtar-<Game>-v0`` (``MINATAR_GAMES``) with:

- the game's minimal action set, as MinAtar's own ``-v1`` ids use (3 to 6 actions);
- observations as uint8 0/1 of shape (10, 10, C) in a ``Box(0, 1, (10, 10, C), uint8)``.
  The cast is ours: the 1.0.15 wheel and the later source under the same version number
  declare different dtypes, and offbench's datasets and agents must not depend on which;
- MinAtar's defaults: sticky actions with probability 0.1 and difficulty ramping;
- a time limit of ``TIME_LIMIT`` steps, where MinAtar has none (see there);
- seeding through ``reset(seed=...)``: a seeded reset builds a fresh MinAtar game, so the
  episode depends on the seed alone (MinAtar keeps the last action, which sticky actions
  repeat, across its own resets).

The ``minatar`` package is GPL-3. offbench imports it only when such an env is made (the
optional extra ``offbench[minatar]``) and copies none of its code.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from offbench.envs.extras import require_extra
from offbench.errors import InvalidInputError

# offbench id -> MinAtar's game name
MINATAR_GAMES = {
    "offbench/MinAtar-Asterix-v0": "asterix",
    "offbench/MinAtar-Breakout-v0": "breakout",
    "offbench/MinAtar-Freeway-v0": "freeway",
    "offbench/MinAtar-Seaquest-v0": "seaquest",
    "offbench/MinAtar-SpaceInvaders-v0": "space_invaders",
}
# MinAtar's episodes end only when the game does, and a good player of Breakout,
# Seaquest or SpaceInvaders can play on and on: an evaluation must end. 10,000 steps is
# four times Freeway's own fixed 2,500-step game (never cut), far past what random and
# learning policies reach, and costs about a second per episode at MinAtar's speed.
TIME_LIMIT = 10_000
STICKY_ACTION_PROB = 0.1  # MinAtar's default (Young & Tian 2019, section 3)


class MinAtarEnv(gymnasium.Env):
    """One MinAtar game through Gymnasium's API; see the module docstring."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, game: str, sticky_action_prob: float = STICKY_ACTION_PROB,
                 difficulty_ramping: bool = True) -> None:
        ids = {g: env_id for env_id, g in MINATAR_GAMES.items()}
        if game not in ids:
            # kwargs can come from a dataset's env_spec: name what is accepted
            raise InvalidInputError(f"MinAtar game {str(game)[:40]!r} is not one of "
                                    f"{', '.join(sorted(ids))}")
        require_extra(ids[game])
        self._game_name = game
        self._sticky = float(sticky_action_prob)
        self._ramping = bool(difficulty_ramping)
        game_env = self._new_game()
        self._actions = tuple(int(a) for a in game_env.minimal_action_set())
        shape = tuple(int(s) for s in game_env.state_shape())
        self.action_space = gymnasium.spaces.Discrete(len(self._actions))
        self.observation_space = gymnasium.spaces.Box(0, 1, shape, np.uint8)
        self._game = None

    def _new_game(self):
        from minatar import Environment  # lazy: the optional extra offbench[minatar]

        return Environment(self._game_name, sticky_action_prob=self._sticky,
                           difficulty_ramping=self._ramping)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None or self._game is None:
            # A fresh game: no last action carried over from an earlier episode. Its
            # RandomState (sticky actions and the game's own draws) comes from Gymnasium's.
            self._game = self._new_game()
            self._game.seed(int(self.np_random.integers(2**32)))
        self._game.reset()
        return self._observation(), {}

    def step(self, action):
        if self._game is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        reward, done = self._game.act(self._actions[int(action)])
        return self._observation(), float(reward), bool(done), False, {}

    def _observation(self) -> np.ndarray:
        return np.asarray(self._game.state()).astype(np.uint8)

    @property
    def game(self) -> str:
        """MinAtar's name of the game (``breakout``, ``space_invaders``, ...)."""
        return self._game_name
