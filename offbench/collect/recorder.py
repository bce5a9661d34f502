"""Records environment steps, episode by episode, into the flat on-disk layout.

Observations keep their native dtype and shape: a uint8 image (MiniGrid's 7x7x3 view) stays
uint8, so a dataset holds what the env emitted and is a quarter of the float32 size.
Float observations are stored as float32 (what every classic-control env emits anyway).
"""

from __future__ import annotations

import numpy as np

from offbench.data.dataset import native_observations as native


class EpisodeRecorder:
    """Accumulates transitions; ``arrays()`` returns what ``store.write_dataset`` takes.

    Use ``reset(obs)`` at the start of each episode and ``step(...)`` after every
    env step. Terminations and truncations are kept apart, as Gymnasium reports them.
    """

    def __init__(self) -> None:
        self._obs: list[np.ndarray] = []
        self._actions: list[int] = []
        self._rewards: list[float] = []
        self._term: list[bool] = []
        self._trunc: list[bool] = []
        self._starts: list[int] = []
        self._finals: list[np.ndarray] = []
        self._current: np.ndarray | None = None

    @property
    def num_steps(self) -> int:
        return len(self._actions)

    @property
    def num_episodes(self) -> int:
        return len(self._finals)

    def reset(self, obs) -> None:
        """Begin an episode at ``obs`` (closing a still-open one as truncated)."""
        self.close()
        self._current = np.asarray(obs)
        self._starts.append(len(self._actions))

    def step(self, action, reward, next_obs, terminated: bool, truncated: bool) -> None:
        """Record one transition from the current observation."""
        if self._current is None:
            raise RuntimeError("EpisodeRecorder.step() before reset()")
        self._obs.append(self._current)
        self._actions.append(int(action))
        self._rewards.append(float(reward))
        self._term.append(bool(terminated))
        self._trunc.append(bool(truncated))
        self._current = np.asarray(next_obs)
        if terminated or truncated:
            self._finals.append(self._current)
            self._current = None

    def close(self) -> None:
        """End an open episode. A collection budget cutting an episode short is a
        truncation (the MDP did not end), so we mark it as one; an episode with no
        step at all is dropped."""
        if self._current is None:
            return
        if self._starts and self._starts[-1] == len(self._actions):
            self._starts.pop()
        else:
            self._trunc[-1] = True
            self._finals.append(self._current)
        self._current = None

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded data as contiguous arrays (closes any open episode)."""
        self.close()
        if not self._actions:
            raise RuntimeError("no transitions were recorded")
        return {
            "observations": native(np.stack(self._obs)),
            "actions": np.asarray(self._actions, dtype=np.int64),
            "rewards": np.asarray(self._rewards, dtype=np.float32),
            "terminations": np.asarray(self._term, dtype=bool),
            "truncations": np.asarray(self._trunc, dtype=bool),
            "episode_starts": np.asarray(self._starts, dtype=np.int64),
            "final_observations": native(np.stack(self._finals)),
        }

