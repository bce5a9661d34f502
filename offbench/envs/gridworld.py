"""The 4x8 grid world of the DIQL paper (its Figure 7), with exact ground-truth Q*.

The paper gives no text map, so the default layout below is offbench's own.

Cells are numbered row-major, ``state = row * cols + col``. Two observation encodings:
``observation="onehot"`` (default) is the one-hot of that number over *all* cells (wall
cells have an index but are never occupied), so no two cells are nearer than any
others; ``observation="rowcol"`` is ``(row / (rows - 1), col / (cols - 1))`` in [0, 1],
where neighbouring cells have nearby observations (the premise of DIQL's distance
term, its sections 5 and 5.2). Actions: 0 up, 1 down, 2 left, 3 right; a move into a wall or off the
map leaves the agent where it is.

Rewards, by default: every step costs ``step_reward = -1``, the step into the goal
included, and the episode terminates there, so an episode's return is minus its
length and the optimal return is minus the shortest-path length. ``goal_reward``
is a bonus *added* to the step into the goal (default 0).

Ground truth treats the MDP as infinite-horizon discounted and ignores the
100-step time limit: the limit is a truncation, offline targets bootstrap through
truncations, so the Q* the learners should approach is the un-truncated one.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from offbench.errors import OffbenchError

# Walls in columns 3 and 5 force a serpentine: down and across at the bottom, up
# and across at the top, down again to the goal (16 steps; Manhattan distance 10).
# (1,7), (0,7) and (3,0) are dead ends, so some actions are far from optimal.
DEFAULT_LAYOUT = (
    "S..#....",
    ".#.#.#..",
    "...#.#.#",
    ".#...#.G",
)
LAYOUT_CHARS = {"S": "start", "G": "goal", "#": "wall", ".": "free"}
# observation= value -> what the catalog and the docs say about it
OBSERVATIONS = {
    "onehot": "one-hot of the cell number over all cells (no notion of near)",
    "rowcol": "normalized (row, col): (row / (rows - 1), col / (cols - 1)) in [0, 1]",
}
# (d_row, d_col) of actions 0 up, 1 down, 2 left, 3 right
MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])


def parse_layout(layout: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Validate a text map (rows as a list or one multi-line string); return its rows."""
    rows = layout.strip().splitlines() if isinstance(layout, str) else list(layout)
    rows = [row.strip() for row in rows]
    if not rows or not rows[0]:
        raise OffbenchError("Grid layout is empty: give rows of S (start), G (goal), # (wall), .")
    if any(len(row) != len(rows[0]) for row in rows):
        lengths = sorted({len(row) for row in rows})
        raise OffbenchError(f"Grid layout rows have different lengths {lengths}: make them equal.")
    bad = sorted(set("".join(rows)) - set(LAYOUT_CHARS))
    if bad:
        raise OffbenchError(f"Grid layout has unknown characters {bad}: use only S, G, # and '.'.")
    for char in "SG":
        count = "".join(rows).count(char)
        if count != 1:
            what = f"{count} '{char}' ({LAYOUT_CHARS[char]}) tiles"
            raise OffbenchError(f"Grid layout has {what}: it needs exactly one.")
    return tuple(rows)


def value_iteration(
    next_state: np.ndarray,
    reward: np.ndarray,
    terminal: np.ndarray,
    gamma: float,
    tol: float = 1e-12,
    max_iters: int = 1_000_000,
) -> np.ndarray:
    """Q* of a deterministic tabular MDP by value iteration, to sup-norm change < ``tol``.

    Q(s, a) <- r(s, a) + gamma * (1 - terminal[s']) * max_a' Q(s', a'),  s' = next_state[s, a].
    (Bellman optimality; Sutton & Barto 2018, section 4.4.) Returns float64 (S, A).
    """
    q = np.zeros(next_state.shape, dtype=np.float64)
    continues = gamma * ~terminal[next_state]
    for _ in range(max_iters):
        new_q = reward + continues * q.max(axis=1)[next_state]
        delta = np.max(np.abs(new_q - q))
        q = new_q
        if delta < tol:
            return q
    raise RuntimeError(f"value iteration did not converge in {max_iters} iterations")


class GridWorldEnv(gym.Env):
    """Grid world from a text map; see the module docstring for dynamics and rewards.

    Args:
        layout: rows of ``S`` start, ``G`` goal, ``#`` wall, ``.`` free (list or one string).
        step_reward: reward of every step (default -1).
        goal_reward: bonus added to the step that enters the goal (default 0).
        gamma: discount used by the ground truth ``q_star()`` / ``v_star()``.
        observation: ``"onehot"`` (default) or ``"rowcol"``; see the module docstring.
        render_mode: ``None`` or ``"ansi"`` (the map as text, ``A`` marks the agent).
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        layout: str | list[str] | tuple[str, ...] = DEFAULT_LAYOUT,
        step_reward: float = -1.0,
        goal_reward: float = 0.0,
        gamma: float = 0.99,
        observation: str = "onehot",
        render_mode: str | None = None,
    ) -> None:
        if observation not in OBSERVATIONS:
            raise OffbenchError(
                f"observation={observation!r} is unknown: use one of {', '.join(OBSERVATIONS)}."
            )
        if not 0.0 <= gamma < 1.0:
            raise OffbenchError(f"gamma={gamma} is out of range: use 0 <= gamma < 1.")
        if render_mode not in (None, "ansi"):
            raise OffbenchError(f"render_mode={render_mode!r} is unsupported: use None or 'ansi'.")
        self.layout = parse_layout(layout)
        self.rows, self.cols = len(self.layout), len(self.layout[0])
        self.num_cells = self.rows * self.cols
        self.step_reward, self.goal_reward = float(step_reward), float(goal_reward)
        self.gamma = float(gamma)
        self.render_mode = render_mode
        self.observation = observation
        obs_dim = self.num_cells if observation == "onehot" else 2
        self.observation_space = spaces.Box(0.0, 1.0, (obs_dim,), np.float32)
        self.action_space = spaces.Discrete(len(MOVES))

        grid = np.array([list(row) for row in self.layout])
        self._wall = (grid == "#").ravel()
        self.start_state = int(np.flatnonzero(grid == "S")[0])
        self.goal_state = int(np.flatnonzero(grid == "G")[0])
        self._next, self._reward, self._terminal = self._build_table()
        self._q_star: np.ndarray | None = None
        if self.shortest_path_length() is None:
            raise OffbenchError("Grid layout has no path from S to G: open a gap in the walls.")
        self._state = self.start_state

    def _build_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r, c = np.divmod(np.arange(self.num_cells), self.cols)
        nr, nc = r[:, None] + MOVES[:, 0], c[:, None] + MOVES[:, 1]
        inside = (nr >= 0) & (nr < self.rows) & (nc >= 0) & (nc < self.cols)
        target = np.where(inside, nr * self.cols + nc, 0)
        blocked = ~inside | self._wall[target]
        next_state = np.where(blocked, np.arange(self.num_cells)[:, None], target)
        terminal = np.zeros(self.num_cells, dtype=bool)
        terminal[self.goal_state] = True
        reward = self.step_reward + self.goal_reward * (next_state == self.goal_state)
        # Walls and the goal are never acted from: a zero-reward self-loop gives them
        # Q* = 0 and keeps the Bellman equation exact on every row of the table.
        never_acted = self._wall | terminal
        next_state[never_acted] = np.flatnonzero(never_acted)[:, None]
        reward[never_acted] = 0.0
        return next_state.astype(np.int64), reward.astype(np.float64), terminal

    # ---- ground truth and helpers -------------------------------------------------

    def transition_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(next_state (S, A) int64, reward (S, A) float64, terminal (S,) bool), S = all cells.

        ``terminal[next_state[s, a]]`` is the ``terminated`` flag of that step. Rows of
        walls and of the goal are zero-reward self-loops (never visited as a source).
        """
        return self._next.copy(), self._reward.copy(), self._terminal.copy()

    def q_star(self) -> np.ndarray:
        """Exact optimal Q (num_cells, 4), float64; 0 on wall and goal rows."""
        if self._q_star is None:
            self._q_star = value_iteration(self._next, self._reward, self._terminal, self.gamma)
        return self._q_star.copy()

    def v_star(self) -> np.ndarray:
        """Exact optimal V (num_cells,) = max_a Q*(s, a)."""
        return self.q_star().max(axis=1)

    def valid_states(self) -> np.ndarray:
        """Indices of the cells the agent can occupy (non-wall, goal included)."""
        return np.flatnonzero(~self._wall)

    def decision_states(self) -> np.ndarray:
        """Non-wall, non-goal cells: the states a transition can start from."""
        return np.flatnonzero(~self._wall & ~self._terminal)

    def state_to_obs(self, states) -> np.ndarray:
        """Float32 observations (this env's encoding) for an int or an array of state indices."""
        states = np.asarray(states)
        if self.observation == "onehot":
            return np.eye(self.num_cells, dtype=np.float32)[states]
        r, c = np.divmod(states, self.cols)
        # a one-row or one-column map has a single coordinate value: put it at 0
        rows, cols = max(self.rows - 1, 1), max(self.cols - 1, 1)
        return np.stack([r / rows, c / cols], axis=-1).astype(np.float32)

    def obs_to_state(self, obs) -> np.ndarray | int:
        """State index (or indices, for a batch) of observations in this env's encoding."""
        obs = np.asarray(obs)
        if self.observation == "onehot":
            states = obs.argmax(axis=-1)
        else:
            r = np.rint(obs[..., 0] * max(self.rows - 1, 1)).astype(np.int64)
            c = np.rint(obs[..., 1] * max(self.cols - 1, 1)).astype(np.int64)
            states = r * self.cols + c
        return int(states) if states.ndim == 0 else states

    def shortest_path_length(self) -> int | None:
        """Fewest steps from start to goal (breadth-first search), None if unreachable."""
        dist = np.full(self.num_cells, -1)
        dist[self.start_state], frontier = 0, [self.start_state]
        while frontier:
            reached = []
            for s in frontier:
                for t in self._next[s]:
                    if dist[t] < 0:
                        dist[t] = dist[s] + 1
                        reached.append(t)
            frontier = reached
        return int(dist[self.goal_state]) if dist[self.goal_state] >= 0 else None

    def optimal_return(self) -> float:
        """Undiscounted return of the greedy-Q* policy from the start (the expert score).

        With the default rewards this is -(shortest path length).
        """
        q, state, total = self.q_star(), self.start_state, 0.0
        for _ in range(self.num_cells):
            action = int(q[state].argmax())
            total += float(self._reward[state, action])
            state = int(self._next[state, action])
            if self._terminal[state]:
                return total
        raise OffbenchError(
            "The optimal policy never reaches the goal with these rewards: "
            "make step_reward negative or goal_reward positive."
        )

    # ---- Gymnasium API ------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start at S, or at ``options["state"]`` (a decision state) if given."""
        super().reset(seed=seed)
        self._state = self.start_state
        if options and "state" in options:
            state = int(options["state"])
            if state not in self.decision_states():
                raise OffbenchError(
                    f"Cannot start at state {state}: it is a wall, the goal, "
                    "or off the map; pick one of decision_states()."
                )
            self._state = state
        return self.state_to_obs(self._state), {"state": self._state}

    def step(self, action):
        if not self.action_space.contains(action):
            raise OffbenchError(f"Action {action!r} is invalid: use 0 up, 1 down, 2 left, 3 right.")
        action = int(action)
        reward = float(self._reward[self._state, action])
        self._state = int(self._next[self._state, action])
        terminated = bool(self._terminal[self._state])
        return self.state_to_obs(self._state), reward, terminated, False, {"state": self._state}

    def render(self) -> str | None:
        if self.render_mode != "ansi":
            return None
        r, c = divmod(self._state, self.cols)
        rows = [list(row) for row in self.layout]
        rows[r][c] = "A"
        return "\n".join("".join(row) for row in rows) + "\n"
