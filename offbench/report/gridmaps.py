"""Grid-world pictures: the dataset's coverage map and each method's greedy policy on the map.

Both are drawn on the grid itself (walls black, start blue, goal green), headless and
deterministic like the other figures (``curves.figure_png``):

- coverage: for every cell, an arrow per action; solid black if the (cell, action) pair
  is in the dataset, faint grey if not; the support-optimal path (the best route using
  only in-data pairs) traced in blue;
- policy: per method, the greedy action of every cell as an arrow (black in the data,
  red out of it), and the rollout from the start traced, with what became of it: reached
  the goal (in how many steps), walked into a wall, or looped.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib.colors import ListedColormap

from offbench.report.curves import figure_png, plt

ARROW = {0: (0.0, -1.0), 1: (0.0, 1.0), 2: (-1.0, 0.0), 3: (1.0, 0.0)}  # (dx, dy) on screen


def greedy_rollout(env, actions: np.ndarray, horizon: int) -> dict[str, Any]:
    """Follow a per-state action table from the start on the exact model.

    ``actions`` (num_cells,) int. Returns ``{"states", "outcome", "steps", "return"}`` with
    outcome ``"goal"``, ``"wall"`` (an action that leaves the agent in place) or ``"loop"``
    (a state revisited: deterministic dynamics repeat forever), ``"time"`` otherwise.
    """
    next_state, reward, terminal = env.transition_table()
    state, states, total, seen = env.start_state, [env.start_state], 0.0, {env.start_state}
    outcome = "time"
    for _ in range(horizon):
        action = int(actions[state])
        total += float(reward[state, action])
        nxt = int(next_state[state, action])
        states.append(nxt)
        if terminal[nxt]:
            outcome = "goal"
            break
        if nxt == state:
            outcome = "wall"
            break
        if nxt in seen:
            outcome = "loop"
            break
        seen.add(nxt)
        state = nxt
    return {"states": states, "outcome": outcome, "steps": len(states) - 1, "return": total}


def describe(rollout: dict[str, Any]) -> str:
    return {"goal": f"reaches the goal in {rollout['steps']} steps",
            "wall": f"walks into a wall after {rollout['steps'] - 1} steps",
            "loop": f"loops after {rollout['steps']} steps",
            "time": "runs out of time"}[rollout["outcome"]]


def _draw_map(ax, env) -> None:
    """The layout as a picture: free white, walls black, start blue, goal green."""
    kinds = {".": 0, "#": 1, "S": 2, "G": 3}
    grid = np.array([[kinds[ch] for ch in row] for row in env.layout])
    cmap = ListedColormap(["#ffffff", "#222222", "#cfe3ff", "#bfeabf"])
    ax.imshow(grid, cmap=cmap, vmin=0, vmax=3)
    ax.set_xticks(np.arange(-0.5, env.cols, 1), minor=True)
    ax.set_yticks(np.arange(-0.5, env.rows, 1), minor=True)
    ax.grid(which="minor", color="#999999", linewidth=0.5)
    ax.tick_params(which="both", length=0, labelbottom=False, labelleft=False)


def _arrow(ax, state: int, action: int, cols: int, color: str, width: float) -> None:
    r, c = divmod(state, cols)
    dx, dy = ARROW[action]
    ax.annotate("", xy=(c + 0.38 * dx, r + 0.38 * dy), xytext=(c + 0.08 * dx, r + 0.08 * dy),
                arrowprops={"arrowstyle": "-|>", "color": color, "lw": width})


def _trace(ax, states: list[int], cols: int, color: str) -> None:
    r, c = np.divmod(np.asarray(states), cols)
    jitter = np.linspace(-0.08, 0.08, len(states))  # revisits stay visible
    ax.plot(c + jitter, r + jitter, color=color, lw=2.2, alpha=0.8, marker="o", ms=3)


def coverage_png(env, support: np.ndarray, best_states: list[int], dataset_id: str,
                 best_return: float) -> bytes:
    """The dataset's (cell, action) coverage with the support-optimal path traced."""
    fig, ax = plt.subplots(figsize=(1.1 * env.cols + 1, 1.1 * env.rows + 1), dpi=100)
    _draw_map(ax, env)
    for s in env.decision_states():
        for a in range(support.shape[1]):
            inside = bool(support[s, a])
            _arrow(ax, s, a, env.cols, "#111111" if inside else "#cccccc", 1.4 if inside else 0.8)
    _trace(ax, best_states, env.cols, "#1f5fbf")
    share = support[env.decision_states()].mean()
    ax.set_title(f"{dataset_id}: {share:.0%} of pairs in the data (black arrows)\n"
                 f"blue: best in-data route, return {best_return:g}", fontsize=9)
    return figure_png(fig)


def policy_png(env, policies: dict[str, dict[str, Any]], support: np.ndarray,
               dataset_id: str) -> bytes:
    """One panel per method: greedy arrows (red = out of the data) and the rollout traced.

    ``policies``: method -> ``{"actions": (num_cells,) int, "rollout": greedy_rollout(...),
    "note": str}``.
    """
    n = max(1, len(policies))
    fig, axes = plt.subplots(n, 1, figsize=(1.1 * env.cols + 1, (1.1 * env.rows + 0.8) * n),
                             dpi=100, squeeze=False)
    for ax, (algo, pol) in zip(axes[:, 0], policies.items(), strict=False):
        _draw_map(ax, env)
        for s in env.decision_states():
            a = int(pol["actions"][s])
            _arrow(ax, s, a, env.cols, "#111111" if support[s, a] else "#d62728", 1.6)
        _trace(ax, pol["rollout"]["states"], env.cols, "#1f5fbf")
        ax.set_title(f"{algo}: {describe(pol['rollout'])}{pol.get('note', '')}", fontsize=9)
    fig.suptitle(f"{dataset_id}: greedy policies (red arrow = action not in the data)",
                 fontsize=9)
    return figure_png(fig)
