"""The one map from a run-protocol setting to the flag that asks for it.

Every refusal that tells the user how to change a setting names its flag from here (the
agents' option checks, the protocol's, reuse and resume, the reports' like-for-like
rules). Torch-free and below every layer, so each of them may read it.
"""

from __future__ import annotations

from collections.abc import Collection

# `offbench eval`'s flags; a setting without a flag of its own is asked for with --set.
FLAGS = {"num_updates": "--steps", "eval_every": "--eval-every",
         "eval_episodes": "--eval-episodes", "log_every": "--set log_every",
         "precision": "--precision", "final_eval_episodes": "--set final_eval_episodes",
         "split": "--split", "split_fraction": "--set split_fraction",
         "split_seed": "--set split_seed"}


def flag_for(name: str, command_flags: Collection[str] | None = None) -> str:
    """The flag that asks for setting ``name``: its own (when the command has it:
    ``command_flags``, default every one of :data:`FLAGS`), else ``--set NAME``."""
    own = FLAGS.get(name)
    if own is None or own.startswith("--set ") or (
            command_flags is not None and own not in command_flags):
        return f"--set {name}"
    return own


def own_flag(name: str) -> str | None:
    """``name``'s flag of its own (``--steps``), or None where it is set with ``--set``."""
    flag = flag_for(name)
    return None if flag.startswith("--set ") else flag
