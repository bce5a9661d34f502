"""The run protocol's fields as a run records them: which ones make two runs the same
run, which a score depends on, and how a fix spells each (flags: :mod:`offbench.flags`).

The settings themselves (``RunProtocol``, its bounds and defaults) are training's; a run
folder only records them, and these names are what reuse and resume compare. Kept free
of torch: the CLI checks its flags with them before anything heavy loads.
"""

from __future__ import annotations

from typing import Any

from offbench.data.split import DEFAULT_FRACTION
from offbench.flags import own_flag

# More seeds than this is a typo (0-100000), not an experiment; each seed is a run folder.
MAX_SEEDS = 1000
# The protocol fields config.json records (num_updates aside, a resume may extend it).
PROTOCOL_KEYS = ("num_updates", "eval_every", "eval_episodes", "log_every", "precision",
                 "final_eval_episodes", "split", "split_fraction", "split_seed")
# The protocol fields a score depends on (log_every only thins the metrics log).
COMPARED = ("num_updates", "eval_every", "eval_episodes", "precision", "final_eval_episodes",
            "split", "split_fraction", "split_seed")
# What a run means by a protocol field it does not record: the field was off (runs from
# before it existed, and v1 runs, which leave it out).
DEFAULTS = {"final_eval_episodes": 0}
# What the agent trains on: every transition, or the training episodes of the dataset's
# validation split (offbench.data.split).
SPLITS = ("all", "train")
# A run recorded before the split existed trained on all the data.
SPLIT_DEFAULTS = {"split": "all", "split_fraction": DEFAULT_FRACTION, "split_seed": 0}


def with_split_defaults(protocol: dict[str, Any]) -> dict[str, Any]:
    """A recorded protocol with the split fields an older run lacks (it trained on all)."""
    return {**SPLIT_DEFAULTS, **protocol}


def spelled(name: str, value: Any) -> str:
    """The flags that ask for ``name = value``: ``--eval-every 100``, ``--precision bf16``,
    ``--set hidden=64,64`` (a protocol field's own flag, else an agent option)."""
    text = ",".join(map(str, value)) if isinstance(value, list | tuple) else str(value)
    flag = own_flag(name)
    return f"--set {name}={text}" if flag is None else f"{flag} {text}"
